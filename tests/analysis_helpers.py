"""Test helpers shared by the analysis tests: synthetic runs with known statistics, written through the
store's own API (queue, claim, fenced record and trace writes, complete), and a pdflatex check."""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import pytest

from lqrrepro.learn.sink import TestRecord
from lqrrepro.recipe import Recipe
from lqrrepro.store import sweep
from lqrrepro.store.store import Provenance, Store

PUBLISHED_CSV = Path(__file__).resolve().parent.parent / "lqrrepro" / "data" / "published-table1.csv"

Returns = Callable[[str, str, int], Sequence[tuple[float, float]]]
"(variant, env, seed) -> [(learning_time, return), ...] in test order"
Trace = Callable[[str, str, int], Mapping[str, list]]


def fill_store(url: str, recipe: Recipe, returns: Returns, trace: Trace | None = None) -> int:
    """Queue the recipe's sweep and complete every run with the given test returns; return runs written."""
    provenance = Provenance(lqrrepro_version="test", python_version=platform.python_version(), device="cpu")
    written = 0
    with Store.open(url) as store:
        store.queue(sweep.expand(recipe, sweep.select(recipe)))
        while True:
            claim = store.claim(
                worker="test", host="test", cohort_size=64, lease_s=600, provenance=provenance
            )
            if claim is None:
                break
            records = {}
            for run in claim.runs:
                points = returns(claim.variant, claim.env, run.seed)
                full = recipe.task(claim.env).steps_per_episode  # full-length episodes: the flyer's rule
                records[run.run_id] = [
                    TestRecord(run.seed, i, 10 * (i + 1), int(t * 100), t, r, full, 0.0, 1.0)
                    for i, (t, r) in enumerate(points)
                ]
                if trace is not None:
                    data = trace(claim.variant, claim.env, run.seed)
                    store.write_trace(claim.token, run.run_id, len(points) - 1, data)
            store.write_records(claim.token, records)
            store.complete(claim.token, [r.run_id for r in claim.runs])
            written += len(claim.runs)
    return written


def require_pdflatex() -> None:
    """Skip without pdflatex, unless CI is set (then it is a failure: .ci/run installs it)."""
    if shutil.which("pdflatex") is None:
        if os.environ.get("CI"):
            pytest.fail("CI is set but pdflatex is missing: .ci/run installs texlive-latex-base")
        pytest.skip("pdflatex not installed (apt-get install texlive-latex-base texlive-latex-recommended)")


def run_pdflatex(directory: Path, name: str) -> Path:
    """Compile ``directory/name`` with pdflatex (halting on the first error); return the PDF."""
    require_pdflatex()
    res = subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", name],
        cwd=directory,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stdout[-3000:]
    pdf = directory / (Path(name).stem + ".pdf")
    assert pdf.stat().st_size > 1000
    return pdf


def compile_latex(body: str, tmp_path: Path, preamble: str = "\\usepackage{booktabs}") -> Path:
    """Compile ``body`` ``\\input`` into a plain ``article``."""
    require_pdflatex()
    (tmp_path / "body.tex").write_text(body)
    doc = tmp_path / "doc.tex"
    doc.write_text(
        f"\\documentclass{{article}}\n{preamble}\n\\begin{{document}}\n\\input{{body}}\n\\end{{document}}\n"
    )
    return run_pdflatex(tmp_path, doc.name)


PAPER_TOML = Path(__file__).resolve().parent.parent / "recipes" / "paper.toml"


def write_recipe(directory: Path, name: str, variants: Sequence[str], seeds: int) -> Path:
    """``recipes/paper.toml`` with another name, variants and seed count (everything else as the paper)."""
    import re

    text = PAPER_TOML.read_text()
    text = re.sub(r'(?m)^name = ".*"$', f'name = "{name}"', text, count=1)
    quoted = ", ".join(f'"{v}"' for v in variants)
    text = re.sub(r"(?ms)^variants = \[.*?\]$", f"variants = [{quoted}]", text, count=1)
    text = re.sub(r"(?m)^seeds = \d+$", f"seeds = {seeds}", text, count=1)
    path = directory / f"{name}.toml"
    path.write_text(text)
    return path
