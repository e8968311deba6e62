"""The campaign's guard: test returns of one short run per algorithm and embedding, pinned bit for bit.

The Table 1 campaign (results/paper-seeds0-4/) grows over many sessions and machines; every run in it
must come from the same numbers. ``tests/test_pinned_returns.py`` reruns these short runs and compares
their test returns with ``tests/data/pinned_returns.json`` exactly. If an engine change must change
them, the campaign's runs made before are redone (issue 21); write the file again with

    python tests/pinned_returns.py --write

and say so in the commit. The file records the CPU and kernel path it was written on.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PINNED = Path(__file__).parent / "data" / "pinned_returns.json"

RUNS = (  # (variant, task): every algorithm x embedding of the paper; the learned dynamics with capture, IA
    ("DQN", "pendulum"),
    ("DQN-LQR", "pendulum"),
    ("DQN-LQR-A", "pendulum"),
    ("DQN-LQR-IA", "pendulum"),
    ("DQN-LQR-LD", "pendulum"),
    ("DQN-LQR-IA-LD", "pendulum"),
    ("DDPG", "pendulum"),
    ("DDPG-LQR", "pendulum"),
    ("DDPG-LQR-IA", "pendulum"),
    ("DQN-LQR-IA", "cartpole"),
    ("DDPG-LQR-IA", "flyer"),
)
SEEDS = (0, 1)
OVERRIDES = {  # short, but through warm-up, several target syncs and an LQR re-solve
    "pendulum": ["pendulum.steps_per_episode=40", "pendulum.protocol.learning_episodes=4"],
    "cartpole": ["cartpole.steps_per_episode=40", "cartpole.protocol.learning_episodes=4"],
    "flyer": ["flyer.steps_per_episode=40", "flyer.protocol.learning_steps=160"],
}
COMMON = [
    "protocol.test_interval=1",
    "ddpg.warmup_transitions=50",
    "pendulum.protocol.ddpg_target_interval=5",
    "flyer.protocol.ddpg_target_interval=5",
    "dqn.target_interval=20",
]


def short_run_returns(variant: str, task: str) -> dict[str, list[str] | str]:
    """Seed -> its test returns as ``repr`` strings (every bit), of the short run of (variant, task), and
    ``"params"`` -> a SHA-256 of every learner tensor at its end (early greedy tests can all be equal;
    the weights are not)."""
    import hashlib
    import tempfile

    import torch

    from lqrrepro.learn.cohort import train_cohort
    from lqrrepro.learn.sink import ListSink
    from lqrrepro.recipe import load_recipe

    torch.set_num_threads(1)
    recipe = load_recipe("paper", COMMON + OVERRIDES[task])
    sink = ListSink()
    digest = hashlib.sha256()
    with tempfile.TemporaryDirectory() as checkpoints:
        train_cohort(recipe, variant, task, list(SEEDS), sink, checkpoint_dir=checkpoints)
        for seed in SEEDS:
            learner = torch.load(Path(checkpoints) / f"{recipe.run_key(variant, task, seed)}.pt")["learner"]
            for name in sorted(learner):
                digest.update(learner[name].contiguous().numpy().tobytes())
    out: dict[str, list[str] | str] = {
        str(s): [repr(r.return_) for r in sink.records if r.seed == s] for s in SEEDS
    }
    out["params"] = digest.hexdigest()
    return out


def write() -> None:
    from lqrrepro import kernels

    pinned = {
        "written_on": {
            "cpu_model": kernels.cpu_model(),
            "cpu_isa": kernels.cpu_isa(),
            "kernels": kernels.kernel_path(),
        },  # fmt: skip
        "runs": {f"{v} {t}": short_run_returns(v, t) for v, t in RUNS},
    }
    PINNED.write_text(json.dumps(pinned, indent=1) + "\n")
    print(f"wrote {PINNED}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/pinned_returns.py --write")
    write()
