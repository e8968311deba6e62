"""Slow: DQN and DDPG learn the pendulum swing-up on the paper's protocol (run with ``pytest -m slow``).

Each trains seeds 0, 1, 2 for 400 learning episodes (1200 s of learning time) with the paper recipe and
asserts that at least 2 of the 3 seeds pass a test return of -1000 on 3 consecutive test episodes.
"""

from __future__ import annotations

import pytest
import torch

from lqrrepro.analysis.stats import rise_time
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.sink import ListSink
from lqrrepro.recipe import load_recipe

torch.set_num_threads(1)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["DQN", "DDPG"])
def test_pendulum_rises_above_minus_1000_within_1200_s_for_2_of_3_seeds(variant):
    recipe = load_recipe("paper", ["pendulum.protocol.learning_episodes=400"])
    sink = ListSink()
    train_cohort(recipe, variant, "pendulum", [0, 1, 2], sink)
    rose = []
    for seed in (0, 1, 2):
        recs = sorted((r for r in sink.records if r.seed == seed), key=lambda r: r.test_index)
        rise = rise_time([r.learning_time for r in recs], [r.return_ for r in recs], -1000.0, 1200.0)
        rose.append(not rise.censored and rise.time <= 1200.0)
    assert sum(rose) >= 2, [[round(r.return_) for r in sink.records if r.seed == s] for s in (0, 1, 2)]
