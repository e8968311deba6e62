"""The generated blocks of the docs pages are what their generators print from the committed files now.

A page's block is data (an export under results/ and a hand-written file such as docs/disagreements.toml);
a commit that changes the data without rerunning the page's make target leaves the page saying something
the data no longer say. Each test reruns the generator the Makefile runs and compares it with the block.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _block(page: str, name: str) -> str:
    """The text between ``<!-- begin name -->`` and ``<!-- end name -->`` of ``docs/page``, stripped."""
    text = (ROOT / "docs" / page).read_text()
    return text.split(f"<!-- begin {name} -->")[1].split(f"<!-- end {name} -->")[0].strip()


def _run(*args: str | Path) -> str:
    out = subprocess.run([str(a) for a in args], cwd=ROOT, capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_reproduction_page_is_generated_from_the_committed_export_and_disagreements(tmp_path: Path) -> None:
    # the arguments of `make reproduction-page`; the figures go to tmp_path, the links stay the page's
    printed = _run(sys.executable, "bench/reproduction_page.py", "results/paper-seeds0-4", "--seeds", "0-4",
                   "--figures", tmp_path, "--link", "figures/reproduction",
                   "--explanations", "docs/disagreements.toml")  # fmt: skip
    assert printed == _block("reproduction.md", "reproduction"), (
        "docs/reproduction.md is not what results/paper-seeds0-4 and docs/disagreements.toml give: "
        "run make reproduction-page"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        p.name for p in (ROOT / "docs/figures/reproduction").iterdir()
    ), "docs/figures/reproduction/ does not hold the page's figures: run make reproduction-page"


def test_acrobot_table_is_the_committed_study_or_says_it_has_not_run() -> None:
    block = _block("tasks.md", "acrobot-study")
    export = ROOT / "results/acrobot"
    if not (export / "manifest.json").exists():
        assert block.startswith("Not yet run"), "docs/tasks.md shows a study that results/acrobot/ lacks"
        return
    lqrrepro = Path(sys.executable).with_name("lqrrepro")
    printed = _run(lqrrepro, "table", "--from-export", export, "--recipe", export / "recipe.json",
                   "--format", "markdown", "--allow-partial")  # fmt: skip
    assert printed == block, "docs/tasks.md's study table is not results/acrobot/'s: run make acrobot-table"


@pytest.mark.parametrize(
    "page, block, export, target, page_target",
    [("dqn-reward-scale.md", "dqn-scale-tables", "dqn-reward-scale", "dqn-scale-tables", "dqn-scale-page"),
     ("dqn-reward-scale.md", "dqn-scale-cartpole-tables", "dqn-reward-scale-cartpole",
      "dqn-scale-cartpole-tables", "dqn-scale-page"),
     ("dqn-abstract-slot.md", "dqn-slot-tables", "dqn-abstract-slot", "dqn-slot-tables", "dqn-slot-page"),
     ("end-episodes.md", "end-episodes-tables", "end-episodes", "end-episodes-tables", "end-episodes-page"),
     ("discount.md", "cartpole-gamma-tables", "cartpole-gamma", "cartpole-gamma-tables", "discount-page"),
     ("discount.md", "pendulum-gamma-tables", "pendulum-gamma", "pendulum-gamma-tables", "discount-page"),
     ("dqn-target-interval.md", "dqn-target-tables", "dqn-target-interval", "dqn-target-tables",
      "dqn-target-page")],
)  # fmt: skip
def test_grid_study_tables_are_the_committed_exports_or_say_the_study_has_not_run(
    page: str, block: str, export: str, target: str, page_target: str
) -> None:
    text = _block(page, block)
    if not (ROOT / "results" / export / "manifest.json").exists():
        assert text.startswith("Not yet run"), f"docs/{page} shows a study with no export"
        return
    printed = _run("make", "-s", target)
    assert printed == text, (
        f"docs/{page} is not what results/{export}/ and the campaign's export give: make {page_target}"
    )


def test_bf16_tables_are_the_committed_export() -> None:
    printed = _run("make", "-s", "bf16-tables")
    assert printed == _block("bf16.md", "bf16-tables"), (
        "docs/bf16.md is not results/bf16-pendulum/'s: make bf16-page"
    )


def test_ld_rules_tables_are_the_committed_export() -> None:
    printed = _run("make", "-s", "ld-rules-tables")
    assert printed == _block("ld-rules.md", "ld-rules-tables"), (
        "docs/ld-rules.md is not results/ld-rules/'s: make ld-rules-page"
    )


def test_capture_hold_tables_are_the_committed_probe() -> None:
    printed = _run(sys.executable, "bench/capture_probe.py", "page", "results/capture-hold")
    assert printed == _block("capture-hold.md", "capture-hold"), (
        "docs/capture-hold.md is not what results/capture-hold/ gives: run make capture-hold-page"
    )


def test_flyer_capture_rise_table_is_the_committed_files() -> None:
    printed = _run(sys.executable, "bench/capture_rise.py", "page", "results/flyer-capture-rise")
    assert printed == _block("flyer.md", "flyer-capture-rise"), (
        "docs/flyer.md is not what results/flyer-capture-rise/ gives: run make flyer-capture-rise-page"
    )
