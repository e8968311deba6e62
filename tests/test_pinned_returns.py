"""The campaign's numbers do not move: short runs of every algorithm and embedding give the pinned test
returns bit for bit (tests/pinned_returns.py says why and how to rewrite them)."""

from __future__ import annotations

import json

import pytest
from pinned_returns import PINNED, RUNS, short_run_returns

from lqrrepro import kernels

PINS = json.loads(PINNED.read_text())


def test_the_pinned_file_covers_every_run_and_was_written_on_the_pinned_path():
    assert sorted(PINS["runs"]) == sorted(f"{v} {t}" for v, t in RUNS)
    assert PINS["written_on"]["kernels"].startswith("avx2 mkl=AVX2 aten=AVX2")


@pytest.mark.parametrize("variant,task", RUNS, ids=[f"{v}-{t}" for v, t in RUNS])
def test_short_run_gives_the_pinned_test_returns(variant, task):
    got = short_run_returns(variant, task)
    where = PINS["written_on"]
    assert got == PINS["runs"][f"{variant} {task}"], (
        f"{variant} on {task}: test returns differ from tests/data/pinned_returns.json, written on "
        f"{where['cpu_model']} ({where['cpu_isa']}; {where['kernels']}); here {kernels.cpu_model()} "
        f"({kernels.cpu_isa()}; {kernels.kernel_path()}). An engine change moved the campaign's numbers, "
        f"or this CPU computes other bits on the pinned path (docs/fidelity.md, 'Cohort invariance and CPUs')"
    )
