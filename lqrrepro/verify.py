"""Re-run the first test episodes of some of an export's runs and say whether they come out bit for bit.

``lqrrepro verify EXPORT`` is for a reader of published results (the committed Table 1 export): no
database, only the export directory (:func:`lqrrepro.store.transfer.read_export`).

* **The sample** (:func:`sample_runs`): the done runs of the export (narrowed by ``--variant`` and
  ``--env``) are ranked by ``sha256("<sample seed>:<run key>")``, a pure function of the export and the
  seed. Picks are then spread: each next pick is the run, among those left, whose cell (variant, task)
  has been picked least, then whose algorithm (DQN, DDPG) and task together have been picked least, then
  of the lowest rank. So 3 runs of a full sweep cover both algorithms and 3 tasks; a cell repeats
  only once every cell of the selection has a run.
* **The re-run** (:func:`rerun_first_tests`): each run's recipe is rebuilt from the JSON it was queued
  with (:func:`lqrrepro.recipe.recipe_from_content`), unchanged, and trained from scratch, the sampled
  seeds of one (recipe, variant, task) together in one cohort (a run's numbers do not depend on its
  cohort), one torch thread as a worker, without checkpoints. Training stops through
  ``train_cohort``'s ``should_stop`` once every seed of the cohort has written its K-th test record:
  that hook is read only at the top of a control step, after the step that wrote the record, so nothing
  up to the K-th test differs from the full run (tests/test_verify.py checks this against full runs).
* **The comparison** (:func:`compare_returns`): test return by test return, bit for bit (a NaN, which an
  export stores as empty, matches a NaN); otherwise the absolute and relative difference and how many
  leading significant digits of the two values' shortest round-trip decimals (``repr``) agree.
* **The machines**: the export's side from the ``attempts`` rows of the attempt that wrote each compared
  test (CPU model, ISA, kernel path, torch; "not recorded" in exports older than schema 3), this side
  from :func:`lqrrepro.provenance.collect`.
"""

from __future__ import annotations

import hashlib
import math
import struct
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import Any

from lqrrepro import provenance
from lqrrepro.errors import LqrreproError
from lqrrepro.learn.sink import TestRecord
from lqrrepro.learn.variants import parse_variant
from lqrrepro.recipe import recipe_from_content
from lqrrepro.store.models import RunState
from lqrrepro.store.sweep import format_seeds

__all__ = [
    "ComparedTest",
    "ExportRun",
    "Machine",
    "RunVerdict",
    "VerifyError",
    "VerifyProgress",
    "VerifyReport",
    "compare_returns",
    "export_runs",
    "format_report",
    "matching_digits",
    "rerun_first_tests",
    "sample_rank",
    "sample_runs",
    "select_runs",
    "verify_export",
]

DEFAULT_RUNS = 3
DEFAULT_TESTS = 2
MAX_DIGITS = 17
"significant digits that tell any two doubles apart"


class VerifyError(LqrreproError):
    """A verify request that cannot be answered (no such run, too many tests, a bad count)."""


@dataclass(frozen=True)
class Machine:
    """Where numbers were made: the attempt columns (None where the export predates them)."""

    cpu_model: str | None = None
    cpu_isa: str | None = None
    kernels: str | None = None
    torch_version: str | None = None

    @property
    def recorded(self) -> bool:
        return self.cpu_model is not None or self.cpu_isa is not None or self.kernels is not None

    def short(self) -> str:
        """``AMD EPYC 7B13 avx2``, or ``a CPU not recorded``."""
        if not self.recorded:
            return "a CPU not recorded"
        return " ".join(p for p in (self.cpu_model, self.cpu_isa) if p)

    def describe(self) -> str:
        """``AMD EPYC 7B13 (avx2; kernels avx2 mkl=AVX2 aten=AVX2 numpy=X86_V3; torch 2.13.0)``."""
        torch = f"torch {self.torch_version}" if self.torch_version else None
        if not self.recorded:
            return "a CPU not recorded" + (f" ({torch})" if torch else "")
        extra = [p for p in (self.cpu_isa, self.kernels and f"kernels {self.kernels}", torch) if p]
        return f"{self.cpu_model or 'unknown CPU'}" + (f" ({'; '.join(extra)})" if extra else "")

    def as_dict(self) -> dict[str, str | None]:
        return {"cpu_model": self.cpu_model, "cpu_isa": self.cpu_isa, "kernels": self.kernels,
                "torch_version": self.torch_version}  # fmt: skip


@dataclass(frozen=True)
class ExportRun:
    """One done run of an export, with what verify needs of its records."""

    run_key: str
    recipe_name: str
    recipe_content: str
    variant: str
    env: str
    seed: int
    returns: tuple[float, ...]
    "its test returns by test index 0, 1, ... (as many as are contiguous from 0; NaN for an empty field)"
    learning_steps: tuple[int, ...]
    "the learning steps of each of those tests"
    machines: tuple[tuple[Machine, ...], ...]
    "per test, the machines of the attempt that wrote it (usually one)"

    @property
    def algorithm(self) -> str:
        return parse_variant(self.variant).algorithm

    def describe(self) -> str:
        return f"{self.variant} {self.env} seed {self.seed} ({self.recipe_name}, run key {self.run_key[:12]})"


@dataclass(frozen=True)
class ComparedTest:
    test_index: int
    exported: float
    verified: float
    identical: bool
    "the same 64 bits (any NaN matches a NaN)"
    abs_diff: float
    rel_diff: float
    "abs_diff / max(|exported|, |verified|); 0 for identical values"
    digits: int
    "leading significant digits of the two reprs that agree (all of them when identical)"
    of_digits: int
    "significant digits of the longer of the two reprs (0 for NaN or infinity)"


@dataclass(frozen=True)
class RunVerdict:
    run: ExportRun
    tests: tuple[ComparedTest, ...]
    seconds: float
    "wall time of the re-run (of its cohort, when it shared one)"
    key_matches: bool
    "this lqrrepro gives the rebuilt recipe the export's run key (else it reads the recipe differently)"

    @property
    def identical(self) -> bool:
        return all(t.identical for t in self.tests)

    @property
    def exported_on(self) -> tuple[Machine, ...]:
        return _distinct(m for ms in self.run.machines[: len(self.tests)] for m in ms)

    @property
    def max_abs_diff(self) -> float:
        return max((t.abs_diff for t in self.tests), default=0.0)

    @property
    def max_rel_diff(self) -> float:
        return max((t.rel_diff for t in self.tests), default=0.0)

    @property
    def min_digits(self) -> int:
        return min((t.digits for t in self.tests), default=MAX_DIGITS)


@dataclass(frozen=True)
class VerifyReport:
    directory: Path
    candidates: int
    "done runs of the export that matched the filters"
    tests: int
    "K: the test episodes compared per run"
    sample_seed: int
    runs: tuple[RunVerdict, ...]
    verified_on: Machine

    @property
    def identical(self) -> int:
        return sum(v.identical for v in self.runs)

    @property
    def exported_on(self) -> tuple[Machine, ...]:
        return _distinct(m for v in self.runs for m in v.exported_on)

    def summary(self) -> str:
        """``3 of 3 runs bit-identical (exported on AMD EPYC avx2, verified on AMD EPYC avx2)``."""
        where = "; ".join(m.short() for m in self.exported_on) or Machine().short()
        first = "first test return" if self.tests == 1 else f"first {self.tests} test returns"
        return (f"{self.identical} of {len(self.runs)} runs bit-identical in their {first} "
                f"(exported on {where}, verified on {self.verified_on.short()})")  # fmt: skip

    def as_dict(self) -> dict[str, Any]:
        """The report as plain JSON-able values (NaN as None)."""

        def num(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "export": str(self.directory),
            "candidates": self.candidates,
            "tests": self.tests,
            "sample_seed": self.sample_seed,
            "verified_on": self.verified_on.as_dict(),
            "exported_on": [m.as_dict() for m in self.exported_on],
            "identical": self.identical,
            "summary": self.summary(),
            "runs": [
                {
                    "run_key": v.run.run_key,
                    "recipe": v.run.recipe_name,
                    "variant": v.run.variant,
                    "env": v.run.env,
                    "seed": v.run.seed,
                    "identical": v.identical,
                    "key_matches": v.key_matches,
                    "seconds": v.seconds,
                    "max_abs_diff": num(v.max_abs_diff),
                    "max_rel_diff": num(v.max_rel_diff),
                    "min_digits": v.min_digits,
                    "exported_on": [m.as_dict() for m in v.exported_on],
                    "tests": [
                        {
                            "test_index": t.test_index,
                            "exported": num(t.exported),
                            "verified": num(t.verified),
                            "identical": t.identical,
                            "abs_diff": num(t.abs_diff),
                            "rel_diff": num(t.rel_diff),
                            "digits": t.digits,
                            "of_digits": t.of_digits,
                        }
                        for t in v.tests
                    ],
                }
                for v in self.runs
            ],
        }


@dataclass(frozen=True)
class VerifyProgress:
    """One cohort's re-run so far: for a progress bar."""

    cohort: int
    "0, 1, ... in the order of the re-runs"
    cohorts: int
    label: str
    "``DQN pendulum seeds 0, 3``"
    steps: int
    "learning steps so far (the seeds of a cohort step together)"
    target_steps: int
    "the learning steps of the last compared test in the export (the latest of the cohort's seeds)"
    tests: int
    "compared test records written so far (all seeds)"
    target_tests: int


def _distinct(machines: Iterable[Machine]) -> tuple[Machine, ...]:
    return tuple(dict.fromkeys(machines))


# ------------------------------------------------------------------------------------------------
# Reading the export


def _machine(attempt: Mapping[str, Any]) -> Machine:
    return Machine(attempt.get("cpu_model"), attempt.get("cpu_isa"), attempt.get("kernels"),
                   attempt.get("torch_version"))  # fmt: skip


def export_runs(directory: Path) -> list[ExportRun]:
    """The done runs of the export in ``directory``, in runs.csv order (BadExport for what is not one)."""
    from lqrrepro.store.transfer import IMPORTED, read_export  # pandas: not at ``lqrrepro --help``

    _, source = read_export(directory)
    out = []
    for run in source.values():
        v = run.values
        if v["state"] is not RunState.done:
            continue
        by_index = {e["test_index"]: e for e in run.episodes}
        episodes = []
        while len(episodes) in by_index:
            episodes.append(by_index[len(episodes)])
        attempts = [a for a in run.attempts if a.get("outcome") != IMPORTED]

        def machines(number: int, attempts: list[dict[str, Any]] = attempts) -> tuple[Machine, ...]:
            return _distinct(_machine(a) for a in attempts if a.get("attempt") == number) or (Machine(),)

        out.append(ExportRun(
            run_key=v["run_key"], recipe_name=v["recipe_name"], recipe_content=v["recipe_content"],
            variant=v["variant"], env=v["env"], seed=int(v["seed"]),
            returns=tuple(math.nan if e["return"] is None else float(e["return"]) for e in episodes),
            learning_steps=tuple(int(e["learning_steps"]) for e in episodes),
            machines=tuple(machines(e["attempt"]) for e in episodes),
        ))  # fmt: skip
    return out


def select_runs(runs: Sequence[ExportRun], variants: Sequence[str], envs: Sequence[str]) -> list[ExportRun]:
    """The runs of ``variants`` and ``envs`` (all when empty); a value the export has no done run of is a
    :class:`VerifyError` naming it and the values it has."""
    for flag, wanted, have in (("--variant", variants, [r.variant for r in runs]),
                               ("--env", envs, [r.env for r in runs])):  # fmt: skip
        valid = list(dict.fromkeys(have))
        for value in wanted:
            if value not in valid:
                raise VerifyError(
                    f"{flag} {value}: the export has no done run of it; valid: {', '.join(valid) or 'none'}"
                )
    return [r for r in runs if (not variants or r.variant in variants) and (not envs or r.env in envs)]


# ------------------------------------------------------------------------------------------------
# The sample


def sample_rank(sample_seed: int, run_key: str) -> str:
    """A run's place in the sample order of ``sample_seed``: a hash, the same on every machine."""
    return hashlib.sha256(f"{sample_seed}:{run_key}".encode()).hexdigest()


def sample_runs(runs: Sequence[ExportRun], n: int, sample_seed: int = 0) -> list[ExportRun]:
    """``n`` of ``runs`` (all when fewer), spread over cells, algorithms and tasks (the module docstring)."""
    if n < 1:
        raise VerifyError(f"--runs {n}: verify at least one run (default {DEFAULT_RUNS})")
    left = sorted(runs, key=lambda r: sample_rank(sample_seed, r.run_key))
    picked: list[ExportRun] = []
    cells: dict[tuple[str, str], int] = {}
    algorithms: dict[str, int] = {}
    tasks: dict[str, int] = {}
    while left and len(picked) < n:
        best = min(
            range(len(left)),
            key=lambda i: (cells.get((left[i].variant, left[i].env), 0),
                           algorithms.get(left[i].algorithm, 0) + tasks.get(left[i].env, 0), i),
        )  # fmt: skip
        r = left.pop(best)
        picked.append(r)
        cells[(r.variant, r.env)] = cells.get((r.variant, r.env), 0) + 1
        algorithms[r.algorithm] = algorithms.get(r.algorithm, 0) + 1
        tasks[r.env] = tasks.get(r.env, 0) + 1
    return picked


# ------------------------------------------------------------------------------------------------
# The comparison


def _bits(x: float) -> bytes:
    return b"nan" if math.isnan(x) else struct.pack("<d", x)


def _decimal_digits(x: float) -> tuple[int, str, int]:
    """(sign, significant digits, exponent of the first) of ``repr(x)``, e.g. -795.53 -> (1, '79553', 2)."""
    d = Decimal(repr(x))
    sign, digits, _ = d.as_tuple()
    text = "".join(map(str, digits)).lstrip("0").rstrip("0")
    return sign, text or "0", d.adjusted()


def matching_digits(a: float, b: float) -> int:
    """How many leading significant digits of ``repr(a)`` and ``repr(b)`` agree (the shorter padded with
    zeros, at most 17); 0 when the signs or magnitudes differ, or either is not finite."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return 0
    if a == 0.0 or b == 0.0:
        return MAX_DIGITS if a == b else 0
    (sa, da, ea), (sb, db, eb) = _decimal_digits(a), _decimal_digits(b)
    if sa != sb or ea != eb:
        return 0
    da, db = da.ljust(MAX_DIGITS, "0"), db.ljust(MAX_DIGITS, "0")
    n = 0
    while n < MAX_DIGITS and da[n] == db[n]:
        n += 1
    return n


def compare_returns(test_index: int, exported: float, verified: float) -> ComparedTest:
    """One test return of the export against its re-run."""
    identical = _bits(exported) == _bits(verified)
    finite = math.isfinite(exported) and math.isfinite(verified)
    sig = max((len(_decimal_digits(x)[1]) for x in (exported, verified) if math.isfinite(x)), default=0)
    if identical:
        return ComparedTest(test_index, exported, verified, True, 0.0, 0.0, sig, sig)
    diff = abs(exported - verified) if finite else math.nan
    scale = max(abs(exported), abs(verified))
    rel = diff / scale if finite and scale > 0 else math.nan
    return ComparedTest(
        test_index, exported, verified, False, diff, rel, matching_digits(exported, verified), sig
    )


# ------------------------------------------------------------------------------------------------
# The re-run


class _FirstTests:
    """A sink that keeps the first ``k`` test records of each seed and drops everything else."""

    def __init__(self, k: int) -> None:
        self.k = k
        self.records: dict[int, list[TestRecord]] = {}

    def write_records(self, records: list[TestRecord]) -> None:
        for r in records:
            if r.test_index < self.k:
                self.records.setdefault(r.seed, []).append(r)

    def write_diagnostics(self, seed: int, diag: dict[str, Any]) -> None:
        pass

    def write_trace(self, seed: int, test_index: int, trace: dict[str, list]) -> None:
        pass

    def count(self, seed: int) -> int:
        return len(self.records.get(seed, ()))


def _cohorts(runs: Sequence[ExportRun]) -> list[list[ExportRun]]:
    """The runs grouped by (recipe content, variant, task), in order of first appearance."""
    groups: dict[tuple[str, str, str], list[ExportRun]] = {}
    for r in runs:
        groups.setdefault((r.recipe_content, r.variant, r.env), []).append(r)
    return list(groups.values())


def rerun_first_tests(
    runs: Sequence[ExportRun],
    k: int,
    *,
    on_progress: Callable[[VerifyProgress], None] | None = None,
    device: str = "cpu",
) -> tuple[dict[str, list[TestRecord]], dict[str, float], dict[str, bool]]:
    """Train each run from scratch until its ``k``-th test (the module docstring).

    -> (run key -> its first ``k`` test records, run key -> seconds its cohort took, run key -> whether
    this lqrrepro gives its rebuilt recipe the export's run key)."""
    import torch

    from lqrrepro.learn.cohort import CohortProgress, train_cohort

    records: dict[str, list[TestRecord]] = {}
    seconds: dict[str, float] = {}
    key_matches: dict[str, bool] = {}
    groups = _cohorts(runs)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a worker trains
    try:
        for c, group in enumerate(groups):
            first = group[0]
            recipe = recipe_from_content(first.recipe_content)
            seeds = [r.seed for r in group]
            sink = _FirstTests(k)
            label = f"{first.variant} {first.env} seed{'s' * (len(seeds) > 1)} {format_seeds(seeds)}"
            target = max(r.learning_steps[k - 1] for r in group)

            def progress(p: CohortProgress, c: int = c, label: str = label, target: int = target,
                         sink: _FirstTests = sink, n: int = len(seeds)) -> None:  # fmt: skip
                if on_progress is not None:
                    on_progress(VerifyProgress(c, len(groups), label, int(p.learning_steps.max()), target,
                                               sum(sink.count(s) for s in p.seeds), n * k))  # fmt: skip

            start = time.monotonic()
            train_cohort(
                recipe, first.variant, first.env, seeds, sink, device=device,
                should_stop=lambda sink=sink, seeds=seeds: all(sink.count(s) >= k for s in seeds),
                on_progress=progress,
            )  # fmt: skip
            took = time.monotonic() - start
            for r in group:
                records[r.run_key] = sink.records.get(r.seed, [])
                seconds[r.run_key] = took
                key_matches[r.run_key] = recipe.run_key(r.variant, r.env, r.seed) == r.run_key
    finally:
        torch.set_num_threads(threads)
    return records, seconds, key_matches


def verify_export(
    directory: Path,
    *,
    runs: int = DEFAULT_RUNS,
    tests: int = DEFAULT_TESTS,
    sample_seed: int = 0,
    variants: Sequence[str] = (),
    envs: Sequence[str] = (),
    on_progress: Callable[[VerifyProgress], None] | None = None,
    on_sample: Callable[[list[ExportRun], int], None] | None = None,
) -> VerifyReport:
    """Sample ``runs`` of the export's done runs, re-run their first ``tests`` test episodes, compare.

    ``on_sample(sample, candidates)`` is called once the sample is drawn, before any training."""
    if runs < 1:
        raise VerifyError(f"--runs {runs}: verify at least one run (default {DEFAULT_RUNS})")
    if tests < 1:
        raise VerifyError(f"--tests {tests}: compare at least one test episode (default {DEFAULT_TESTS})")
    candidates = select_runs(export_runs(directory), variants, envs)
    if not candidates:
        raise VerifyError(f"{directory}: the export has no done run to verify")
    sample = sample_runs(candidates, runs, sample_seed)
    short = min(sample, key=lambda r: len(r.returns))
    if len(short.returns) < tests:
        raise VerifyError(
            f"--tests {tests}: {short.describe()} has {len(short.returns)} test episodes in the export; "
            f"valid for this sample: 1 to {len(short.returns)}"
        )
    if on_sample is not None:
        on_sample(sample, len(candidates))
    records, seconds, key_matches = rerun_first_tests(sample, tests, on_progress=on_progress)
    verdicts = []
    for r in sample:
        got = {rec.test_index: rec.return_ for rec in records[r.run_key]}
        compared = tuple(compare_returns(i, r.returns[i], got.get(i, math.nan)) for i in range(tests))
        verdicts.append(RunVerdict(r, compared, seconds[r.run_key], key_matches[r.run_key]))
    p = provenance.collect("cpu")
    here = Machine(p.cpu_model, p.cpu_isa, p.kernels, p.torch_version)
    return VerifyReport(directory, len(candidates), tests, sample_seed, tuple(verdicts), here)


def format_report(report: VerifyReport) -> list[str]:
    """The text report: one block per run (its tests when they differ), the machines, the summary line."""
    lines = []
    for v in report.runs:
        n = len(v.tests)
        if v.identical:
            lines.append(f"{v.run.describe()}: bit-identical, {n} of {n} test returns")
        else:
            differ = sum(not t.identical for t in v.tests)
            lines.append(
                f"{v.run.describe()}: NOT bit-identical, {differ} of {n} test returns differ; max abs "
                f"diff {v.max_abs_diff:.3g}, max rel diff {v.max_rel_diff:.3g}, {v.min_digits} leading "
                "digits agree"
            )
            for t in v.tests:
                if not t.identical:
                    lines.append(
                        f"  test {t.test_index}: exported {t.exported!r}, verified {t.verified!r} "
                        f"({t.digits} of {t.of_digits} digits agree)"
                    )
        lines.append(f"  exported on {'; '.join(m.describe() for m in v.exported_on)}")
        if not v.key_matches:
            lines.append("  note: this lqrrepro gives the rebuilt recipe another run key than the export's "
                         "(it reads the recipe differently)")  # fmt: skip
    lines.append(f"verified on {report.verified_on.describe()}")
    lines.append(report.summary())
    return lines
