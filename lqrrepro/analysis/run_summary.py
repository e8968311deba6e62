"""The lines ``lqrrepro run`` prints after training: per seed, its last test and its rise.

The rise is read with the recipe's rule (:func:`lqrrepro.analysis.stats.rise_rule`) over every test
record of the seed, earlier sessions' too when they share the ``--out`` file, with no run length to
censor at: a seed that has not risen yet says so. Pure: the records come in as stored rows (the
``TestRecord`` fields by their stored names, plus ``variant`` and ``env``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lqrrepro.analysis.stats import RiseRule, RiseTime


@dataclass(frozen=True)
class SeedSummary:
    seed: int
    finished: bool
    "reached its run length (else it stopped: a signal, or should_stop)"
    resumed: bool
    "continued from a checkpoint"
    last_time: float | None
    "learning time of its latest test episode; None before its first"
    last_return: float | None
    rise: RiseTime | None
    "None before its first test episode"
    rule: RiseRule

    @property
    def line(self) -> str:
        """``seed 0: last test -143.21 after 300 s; rose at 240 s (finished)``."""
        state = "finished" if self.finished else "stopped"
        resumed = ", resumed" if self.resumed else ""
        if self.rise is None:
            return f"seed {self.seed}: no test episode yet ({state}{resumed})"
        rule = self.rule
        rose = (
            f"rose at {self.rise.time:.0f} s"
            if not self.rise.censored
            else f"did not rise above {rule.threshold:g}"
            + (f" in {rule.full_episode_steps}-step episodes" if rule.full_episode_steps else "")
        )
        return (
            f"seed {self.seed}: last test {self.last_return:.2f} after {self.last_time:.0f} s; {rose} "
            f"({state}{resumed})"
        )


def seed_summaries(
    rule: RiseRule,
    variant: str,
    env: str,
    seeds: Sequence[int],
    finished: Mapping[int, bool],
    resumed: Mapping[int, bool],
    rows: Iterable[Mapping[str, Any]],
) -> list[SeedSummary]:
    """One :class:`SeedSummary` per seed of ``seeds`` from the test records ``rows`` (in the order they
    were written: of two with the same ``(seed, test_index)``, the later counts). Rows of another
    variant or task (a ``--out`` file shared by several runs) are left out."""
    by_seed: dict[int, dict[int, tuple[float, float, int]]] = {s: {} for s in seeds}
    for row in rows:
        if row["seed"] in by_seed and row.get("variant") == variant and row.get("env") == env:
            by_seed[row["seed"]][row["test_index"]] = (row["learning_time"], row["return"], row["steps"])
    out = []
    for seed in seeds:
        tests = [by_seed[seed][i] for i in sorted(by_seed[seed])]
        rise = last_time = last_return = None
        if tests:
            times, returns, lengths = zip(*tests, strict=True)
            rise = rule.rise(np.asarray(times), np.asarray(returns), math.inf, steps=np.asarray(lengths))
            last_time, last_return, _ = tests[-1]
        out.append(SeedSummary(seed, finished[seed], resumed[seed], last_time, last_return, rise, rule))
    return out
