"""Test helpers over a learner's tensors."""

from __future__ import annotations

from torch import Tensor

from lqrrepro.learn.algorithm import Learner, learner_tensors


def learner_snapshot(learner: Learner) -> dict[str, Tensor]:
    """Copies of every learner tensor (compare before and after)."""
    return {k: t.detach().clone() for k, t in learner_tensors(learner).items()}
