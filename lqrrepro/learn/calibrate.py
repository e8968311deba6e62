"""A short measurement of how fast this machine trains a cohort: ``queue --dry-run``'s fallback rate.

When the database holds no cohort that ``work`` finished for a cost (``store.sweep.cost_key``), the
estimate needs a rate from somewhere, and a constant written into the code would be a guess about
someone else's machine. :func:`calibrate` trains the recipe's own networks on the real loop
(:func:`~lqrrepro.learn.cohort.train_cohort`, one torch thread, as a worker) for a few seconds, with
updates from the first step (the warm-up of a long run is a rounding error of it), and returns the
seed-steps per wall second after the first progress mark (allocation and the first updates excluded).
What it leaves out, and the estimate therefore too: test episodes, the database writes and
checkpoints (together a few percent of a run at the paper's test cadence, see the README), other
workers sharing the machine's memory bandwidth, and the slower steps late in a long run: the flyer's
DDPG and DDPG-LQR seeds 0-2 in the Table 1 campaign (part 10, cohorts of 3, two workers, no study beside
them) trained at about 150 seed-steps/s over their second tenth and 129-131 over their last fifth,
138-140 over the whole run (``results/paper-seeds0-4/test_episodes.csv``, wall times): an early rate
prices such a run about 8 % short, and a few seconds on a near-empty buffer probably more. Why the late
steps are slower is not known. Not the test episodes (6 600-8 400 test steps in every tenth of the
DDPG runs), not replay sampling (the buffer grows by doubling; 48 rows drawn from 3 x 240 000 take about
9 us, from 3 x 10 000 about 8) and probably not a growing Python heap (a flyer DQN-LQR-LD cohort's
object count stayed flat over its first 6 000 steps); one-off measurements on the AMD EPYC in session 17,
not in bench/.
"""

from __future__ import annotations

import time

import torch

from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.sink import NullSink
from lqrrepro.recipe import Recipe, run_length

WARMUP_STEPS = 50
"cohort steps before the measured span (the loop reports progress every 50 steps)"


def calibrate(
    recipe: Recipe, variant: str, env: str, seeds: int, seconds: float, device: str = "cpu"
) -> float:
    """Seed-steps per wall second of a cohort of ``seeds`` seeds of (variant, env), measured for about
    ``seconds`` after the first ``WARMUP_STEPS`` steps (at least two progress marks apart)."""
    steps = run_length(recipe.task(env)).expected_steps
    timed = recipe.replace({"dqn.warmup_transitions": 1, "ddpg.warmup_transitions": 1})
    marks: list[tuple[float, int]] = []  # (wall time, cohort learning steps) at each progress report

    def on_progress(p) -> None:  # noqa: ANN001
        done = int(p.learning_steps.sum())
        if done >= WARMUP_STEPS * len(p.seeds):
            marks.append((time.perf_counter(), done))

    def should_stop() -> bool:
        return len(marks) >= 2 and marks[-1][0] - marks[0][0] >= seconds

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a worker process
    try:
        train_cohort(
            timed, variant, env, list(range(seeds)), NullSink(), on_progress=on_progress,
            should_stop=should_stop, checkpoint_interval_s=float("inf"), device=device,
        )  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    if len(marks) < 2:  # a run shorter than the warm-up and one progress span: no measurement
        raise ValueError(f"{env} runs of {steps} steps are too short to calibrate on")
    (t0, s0), (t1, s1) = marks[0], marks[-1]
    return (s1 - s0) / (t1 - t0)
