"""Issue 4's measurement (not a test): DQN vs DQN-LQR-IA and DDPG vs DDPG-LQR-IA on shortened runs, per task,
rise time and last test returns next to the paper's Table 1 (``lqrrepro/data/published-table1.csv``).

    .venv/bin/python bench/variants_vs_paper.py --seeds 3 --pendulum-episodes 200 --cartpole-episodes 100 \
        --flyer-steps 40000 [--envs pendulum,cartpole,flyer] [--variants DQN,DQN-LQR-IA,DDPG,DDPG-LQR-IA]

A shortened run is censored at its own length (a run that does not rise within it reports that length), so
its rise times are lower bounds where the paper's are longer than the run.
"""

from __future__ import annotations

import argparse
import time
from importlib import resources

import numpy as np
import pandas as pd
import torch

from lqrrepro.analysis.stats import mean_ci, rise_time
from lqrrepro.learn.cohort import train_cohort
from lqrrepro.learn.sink import ListSink
from lqrrepro.recipe import load_recipe


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--envs", default="pendulum,cartpole,flyer")
    p.add_argument("--variants", default="DQN,DQN-LQR-IA,DDPG,DDPG-LQR-IA")
    p.add_argument("--pendulum-episodes", type=int, default=200)
    p.add_argument("--cartpole-episodes", type=int, default=100)
    p.add_argument("--flyer-steps", type=int, default=40_000)
    p.add_argument("--set", dest="overrides", action="append", default=[], help="extra recipe override")
    args = p.parse_args()
    torch.set_num_threads(1)
    overrides = [
        f"pendulum.protocol.learning_episodes={args.pendulum_episodes}",
        f"cartpole.protocol.learning_episodes={args.cartpole_episodes}",
        f"flyer.protocol.learning_steps={args.flyer_steps}",
        *args.overrides,
    ]
    recipe = load_recipe("paper", overrides)
    published = pd.read_csv(resources.files("lqrrepro") / "data" / "published-table1.csv")
    rows = []
    for env in args.envs.split(","):
        task_cfg = recipe.task(env)
        proto = task_cfg.protocol
        run_length = (
            proto.learning_episodes * task_cfg.steps_per_episode
            if proto.learning_episodes
            else proto.learning_steps
        ) * task_cfg.control_step
        for variant in args.variants.split(","):
            sink = ListSink()
            t0 = time.time()
            train_cohort(recipe, variant, env, list(range(args.seeds)), sink)
            wall = time.time() - t0
            rises, lasts, shares = [], [], []
            for seed in range(args.seeds):
                recs = sorted((r for r in sink.records if r.seed == seed), key=lambda r: r.test_index)
                rt = rise_time(
                    [r.learning_time for r in recs], [r.return_ for r in recs], proto.threshold, run_length
                )
                rises.append(rt.time)
                lasts.append(recs[-1].return_)
                shares.append(sink.diagnostics[seed].get("lqr_share", np.nan))
            rise, last = mean_ci(np.array(rises)), mean_ci(np.array(lasts))
            pub = published[(published.variant == variant) & (published.env == env)].iloc[0]
            rows.append({
                "env": env, "variant": variant, "run_s": run_length,
                "rise_s": f"{rise.mean:.0f} +- {rise.ci:.0f}",
                "censored": int(sum(r >= run_length for r in rises)),
                "last_test": f"{last.mean:.1f} +- {last.ci:.1f}",
                "lqr_share": "-" if np.isnan(shares).all() else f"{np.nanmean(shares):.2f}",
                "paper_rise_s": f"{pub.rise_mean_s:g} +- {pub.rise_ci_s:g}",
                "paper_end": f"{pub.end_mean:g} +- {pub.end_ci:g}", "wall_s": round(wall),
            })  # fmt: skip
            print(pd.DataFrame(rows[-1:]).to_string(index=False, header=len(rows) == 1), flush=True)
    print()
    table = pd.DataFrame(rows)
    print("| " + " | ".join(table.columns) + " |")
    print("|" + "---|" * len(table.columns))
    for row in table.itertuples(index=False):
        print("| " + " | ".join(str(x) for x in row) + " |")


if __name__ == "__main__":
    main()
