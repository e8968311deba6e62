"""Table 1 from a database filled through the store's own API with synthetic runs of known statistics."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from analysis_helpers import PUBLISHED_CSV, compile_latex, fill_store, write_recipe
from scipy import stats as sps
from typer.testing import CliRunner

from lqrrepro.analysis.stats import published_cells
from lqrrepro.analysis.table import (
    PartialCellError,
    build_table,
    decimals_for,
    format_mean_ci,
    render_latex,
    render_markdown,
    table_spec,
)
from lqrrepro.cli import app
from lqrrepro.recipe import load_recipe

VARIANTS = ("DQN", "DQN-LQR-IA", "DDPG", "DDPG-LQR-IA")
SEEDS = 3
THRESHOLD = {"pendulum": -1000.0, "cartpole": -400.0, "flyer": -10.0}
RUN_LENGTH = {"pendulum": 2730.0, "cartpole": 9100.0, "flyer": 12000.0}
N_TESTS = 11  # -> end performance over the last ceil(1.1) = 2 test episodes


def rise_index(variant: str, seed: int) -> int | None:
    """The test index at which each synthetic run rises (None: never)."""
    if variant == "DQN" and seed == 2:
        return None
    return (VARIANTS.index(variant) + 2 * seed) % 6


def synthetic_returns(variant: str, env: str, seed: int) -> list[tuple[float, float]]:
    """11 test episodes at learning times 0, L/10, ..., L; below / above the threshold around the rise."""
    thr, length = THRESHOLD[env], RUN_LENGTH[env]
    times = [length * i / 10 for i in range(N_TESTS)]
    k = rise_index(variant, seed)
    scale = abs(thr) / 100
    if k is None:  # above, above, below, ...: never three in a row
        values = [thr + scale if i % 3 != 2 else thr - scale for i in range(N_TESTS)]
    else:
        slope = scale * (1 + seed + VARIANTS.index(variant))
        values = [thr - 50 * scale if i < k else thr + slope * (1 + i) for i in range(N_TESTS)]
        if variant == "DDPG" and seed == 1:  # exactly at the threshold before the rise: does not count
            values[:k] = [thr] * k
        if variant == "DQN-LQR-IA" and seed == 0:  # two above, a dip, then the rise two later
            values[k + 2] = thr - scale
    return list(zip(times, values, strict=True))


def expected_rise(variant: str, env: str, seed: int, at: str = "last") -> float:
    """The first test of the first three in a row above the threshold, or (the recipe's default) the third."""
    k = rise_index(variant, seed)
    if k is None:
        return RUN_LENGTH[env]
    if variant == "DQN-LQR-IA" and seed == 0:
        k += 3
    if at == "last":
        k += 2
    return RUN_LENGTH[env] * k / 10


def expected_end(variant: str, env: str, seed: int) -> float:
    values = [r for _, r in synthetic_returns(variant, env, seed)]
    return (values[-2] + values[-1]) / 2


def expected_cell(values: list[float]) -> tuple[float, float]:
    v = np.array(values)
    return float(v.mean()), float(sps.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


@pytest.fixture(scope="module")
def filled(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    tmp = tmp_path_factory.mktemp("table")
    recipe_path = write_recipe(tmp, "synthetic", VARIANTS, SEEDS)
    url = f"sqlite:///{tmp / 'synthetic.db'}"
    assert fill_store(url, load_recipe(recipe_path), synthetic_returns) == len(VARIANTS) * 3 * SEEDS
    return url, recipe_path


def _cli(*args: str) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return res.stdout


def test_every_table_number_from_the_store(filled: tuple[str, Path]) -> None:
    url, recipe = filled
    table = pd.read_csv(
        pd.io.common.StringIO(_cli("--db", url, "table", "--recipe", str(recipe), "--format", "csv"))
    )
    assert len(table) == len(VARIANTS) * 3
    for row in table.itertuples():
        rises = [expected_rise(row.variant, row.env, s) for s in range(SEEDS)]
        ends = [expected_end(row.variant, row.env, s) for s in range(SEEDS)]
        rm, rc = expected_cell(rises)
        em, ec = expected_cell(ends)
        where = f"{row.variant} {row.env}"
        assert row.rise_mean_s == pytest.approx(rm, rel=1e-12), where
        assert row.rise_ci_s == pytest.approx(rc, rel=1e-12), where
        assert row.end_mean == pytest.approx(em, rel=1e-12), where
        assert row.end_ci == pytest.approx(ec, rel=1e-12), where
        assert row.n == SEEDS
        assert row.rise_censored == (1 if row.variant == "DQN" else 0), where
    # rows in the paper's order within each task, tasks in the paper's order
    assert table["variant"].tolist()[:4] == list(VARIANTS)
    assert list(dict.fromkeys(table["env"])) == ["pendulum", "cartpole", "flyer"]


def test_hand_values_of_one_cell(filled: tuple[str, Path]) -> None:
    # DQN on the pendulum, read at the first of the three: rise indices 0, 2 and never -> 0 s, 546 s,
    # 2730 s (censored)
    assert [expected_rise("DQN", "pendulum", s, at="first") for s in range(3)] == [0.0, 546.0, 2730.0]
    url, recipe = filled
    md = _cli("--db", url, "table", "--recipe", str(recipe), "--format", "markdown", "--rise-at", "first")
    mean = (0 + 546 + 2730) / 3
    ci = sps.t.ppf(0.975, 2) * np.std([0, 546, 2730], ddof=1) / math.sqrt(3)
    m, c = format_mean_ci(mean, ci)
    # s = sqrt(((-1092)^2 + (-546)^2 + 1638^2) / 2) = 1444.58; t_{0.975,2} = 4.3027 -> 4.3027 * s / sqrt 3
    assert (m, c) == ("1092", "3589")
    dqn_row = next(line for line in md.splitlines() if line.startswith("| DQN |"))
    # bold: DQN-LQR-IA has the same mean rise time here (rises at tests 4, 3, 5 -> 1092 s)
    assert f"| **{m}** ± {c} †1 |" in dqn_row
    assert "†k: k runs of the cell never rose" in md and "(3 such runs in all)" in md
    assert "pendulum swing-up -1000" in md and "3 seeds" in md


def test_latex_from_the_store_compiles(filled: tuple[str, Path], tmp_path: Path) -> None:
    url, recipe = filled
    tex = _cli("--db", url, "table", "--recipe", str(recipe))
    assert tex.count("\\midrule") == 2  # under the header, and between the DQN and DDPG families
    assert "$^{\\dagger1}$" in tex and "cart-pole swing-up $-$400" in tex and "2d flyer $-$10" in tex
    compile_latex(tex, tmp_path)


def test_a_short_cell_is_refused_unless_allow_partial(filled: tuple[str, Path], tmp_path: Path) -> None:
    url, _ = filled
    recipe4 = write_recipe(tmp_path, "synthetic", VARIANTS, 4)  # same runs, but 4 seeds asked for
    res = CliRunner().invoke(app, ["--db", url, "table", "--recipe", str(recipe4)])
    assert res.exit_code == 2
    assert res.output.startswith(
        "Error: 12 cells have fewer than the 4 seeds recipe synthetic asks for: DQN on pendulum (3), "
        "DQN on cartpole (3), DQN on flyer (3) and 9 more; finish the runs (lqrrepro work) or pass "
        "--allow-partial"
    )
    tex = _cli("--db", url, "table", "--recipe", str(recipe4), "--allow-partial")
    assert "(n=3)" in tex
    compile_latex(tex, tmp_path)


def test_unknown_format_is_a_one_line_error(filled: tuple[str, Path]) -> None:
    url, recipe = filled
    res = CliRunner().invoke(app, ["--db", url, "table", "--recipe", str(recipe), "--format", "html"])
    assert res.exit_code == 2 and "Error: unknown format 'html'; valid: latex, markdown, csv" in res.output


def test_the_published_table_renders_in_the_papers_layout(tmp_path: Path) -> None:
    spec = table_spec(load_recipe("paper"))
    cells = build_table(published_cells(pd.read_csv(PUBLISHED_CSV)), spec)
    tex = render_latex(cells, spec)
    rows = [line for line in tex.splitlines() if line.split(" & ")[0] in spec.variants]
    assert [r.split(" & ")[0] for r in rows] == list(spec.variants)
    assert rows[0].startswith("DQN & 350 & 46 & $-$802.0 & 3.5 & 2405 & 536")
    assert "\\textbf{245} & 36" in tex and "\\textbf{5470} & 841" in tex
    md = render_markdown(cells, spec)
    assert "| DDPG-LQR-LD | **183** ± 16 | **-731** ± 16 | **805** ± 124 | **-214.0** ± 2.4 |" in md
    compile_latex(tex, tmp_path)


def test_build_table_names_the_missing_cell() -> None:
    spec = table_spec(load_recipe("paper"))
    with pytest.raises(
        PartialCellError, match="^36 cells have fewer than the 20 seeds recipe paper asks for"
    ):
        build_table(pd.DataFrame(columns=["variant", "env", "metric", "mean", "ci", "n", "n_censored"]), spec)
    one = published_cells(pd.read_csv(PUBLISHED_CSV))
    one.loc[(one["variant"] == "DDPG") & (one["env"] == "flyer"), "n"] = 19
    with pytest.raises(
        PartialCellError, match="^cell DDPG on flyer has 19 of the 20 seeds recipe paper asks for;"
    ):
        build_table(one, spec)


@pytest.mark.parametrize(("ci", "d"), [(1493.0, 0), (46.0, 0), (10.0, 0), (9.1, 1), (0.8, 2), (0.04, 3)])
def test_decimals_two_significant_digits_of_the_ci(ci: float, d: int) -> None:
    assert decimals_for(ci) == d


def test_welch_bold_rule_from_the_command(filled: tuple[str, Path]) -> None:
    url, recipe = filled
    ci = pd.read_csv(
        pd.io.common.StringIO(_cli("--db", url, "table", "--recipe", str(recipe), "--format", "csv"))
    )
    welch = _cli("--db", url, "table", "--recipe", str(recipe), "--format", "csv", "--bold", "welch")
    welch_table = pd.read_csv(pd.io.common.StringIO(welch))
    # with 3 seeds the Welch test rarely separates anything: it bolds at least what the CI rule bolds here
    assert (welch_table["rise_bold"] >= ci["rise_bold"]).all() and (
        welch_table["end_bold"] >= ci["end_bold"]
    ).all()
    md = _cli("--db", url, "table", "--recipe", str(recipe), "--format", "markdown", "--bold", "welch")
    assert "two-sided Welch t-test, p >= 0.05" in md
    res = CliRunner().invoke(app, ["--db", url, "table", "--recipe", str(recipe), "--bold", "t"])
    assert res.exit_code == 2 and "Error: unknown bold rule 't'; valid: ci, welch" in res.output


def test_rise_at_last_is_two_test_intervals_after_first_for_every_run_that_rose(
    filled: tuple[str, Path],
) -> None:
    """Analysis-only override on the same database: no rerun, every risen run moves by 2 test intervals."""
    url, recipe = filled

    def cells(at: str) -> pd.DataFrame:
        out = _cli("--db", url, "table", "--recipe", str(recipe), "--format", "csv", "--rise-at", at)
        return pd.read_csv(pd.io.common.StringIO(out)).set_index(["variant", "env"])

    first, last = cells("first"), cells("last")
    for (variant, env), row in last.iterrows():
        interval = RUN_LENGTH[env] / 10  # the synthetic runs test every L/10
        risen = row.n - row.rise_censored
        shift = (row.rise_mean_s - first.loc[(variant, env), "rise_mean_s"]) * row.n
        assert shift == pytest.approx(2 * interval * risen, rel=1e-12), (variant, env)
        assert row.end_mean == first.loc[(variant, env), "end_mean"]
    res = CliRunner().invoke(app, ["--db", url, "compare", "--recipe", str(recipe), "--rise-at", "first"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["--db", url, "table", "--recipe", str(recipe), "--threshold", "moon=1"])
    assert res.exit_code == 2 and "bad --threshold 'moon=1'" in res.output
