"""The values the learner hands out: the record of one test episode, and a warning.

A :class:`TestRecord` is the one type a test episode keeps from the learner to the analysis frames.

The learner builds a :class:`TestRecord` per test episode (``lqrrepro.learn.cohort``), a sink writes it
(``lqrrepro.learn.sink``: JSON lines; ``lqrrepro.store``: the ``test_episodes`` table, whose columns are
these fields), and ``lqrrepro.store.frames`` reads the same names back. ``return`` is a Python keyword,
so the field is ``return_`` and :meth:`TestRecord.row` names it ``return`` (JSON key and column), in one
place. A :class:`LearnerWarning` names the seed it concerns as a field, so the worker pool notes it on
that run's attempt without reading its text. This module imports nothing, so every layer can use it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class TestRecord:
    """One greedy test episode of one run."""

    __test__ = False  # not a pytest class

    seed: int
    test_index: int
    "0, 1, 2, ... in the order the run's test episodes happen"
    learning_episodes: int
    "learning episodes completed before this test"
    learning_steps: int
    "learning control steps before this test"
    learning_time: float
    "learning_steps x control step, seconds (the x axis of every curve)"
    return_: float
    "undiscounted, unscaled sum of the test episode's rewards"
    steps: int
    "control steps of the test episode"
    jerk: float
    "sum over t >= 1 of |u_t - u_{t-1}| (Euclidean norm) x control step"
    wall_time: float
    "seconds of wall-clock the run had spent when the test ended (summed over resumes)"

    def row(self) -> dict[str, int | float]:
        """The record by its stored names (``return`` for ``return_``): a JSON object, a table row."""
        return {column_name(f.name): getattr(self, f.name) for f in dataclasses.fields(self)}


def column_name(field: str) -> str:
    """The stored name of a :class:`TestRecord` field: ``return_`` -> ``return``, the others as they are."""
    return "return" if field == "return_" else field


RECORD_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(TestRecord))
"the fields of a test record, in order"

FLOAT_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(TestRecord) if f.type == "float")
"the float fields (a NaN is stored as NULL)"


@dataclass(frozen=True)
class LearnerWarning:
    """Something the learner could not do and went on without: a checkpoint it could not read (the
    run starts over) or write (training goes on from memory)."""

    seed: int | None
    "the seed (the run) it concerns; None: the whole cohort"
    message: str
    "what happened and what the learner did about it, without the seed"

    def __str__(self) -> str:
        """The line shown and noted on the attempt: ``seed 3: checkpoint ... not written (...); ...``."""
        return self.message if self.seed is None else f"seed {self.seed}: {self.message}"
