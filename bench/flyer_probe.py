"""Watch the flyer's learners while ``lqrrepro run ... --checkpoint-dir D`` trains, without touching them.

Two steps, both offline with respect to the learner (issue 14):

    # 1. keep every version of the checkpoints a run writes (hard links: the writer renames a new file
    #    over the old one, so a link keeps the old version at no cost)
    python bench/flyer_probe.py watch /tmp/fc/dqnia-s0/ckpt --into /tmp/fc/dqnia-s0/snaps

    # 2. evaluate every kept version: Q at fixed states, TD-target scale, exit share of the replay memory
    python bench/flyer_probe.py eval /tmp/fc/dqnia-s0/snaps --out results/flyer-collapse/probe-dqnia-s0.csv

    # 3. the runs' test episodes as one CSV, and the figures of docs/flyer.md from the CSVs
    python bench/flyer_probe.py records dqnia-s0=/tmp/fc/dqnia-s0/records.jsonl ... \
        --out results/flyer-collapse/test_episodes.csv
    python bench/flyer_probe.py plot results/flyer-collapse --out docs/figures

The checkpoints are read with ``torch.load`` exactly as ``train_cohort`` resumes them; nothing here
imports the cohort loop's private state. ``lqrrepro.analysis.probe`` holds the computations.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import pandas as pd


def watch(dirs: list[Path], into: list[Path], poll_s: float, stop_after_s: float) -> None:
    """Hard-link each new version (new inode) of every ``*.pt`` in ``dirs[i]`` into ``into[i]``."""
    seen: dict[Path, int] = {}
    start = time.monotonic()
    for d in into:
        d.mkdir(parents=True, exist_ok=True)
    while stop_after_s <= 0 or time.monotonic() - start < stop_after_s:
        for src_dir, dst_dir in zip(dirs, into, strict=True):
            for path in sorted(src_dir.glob("*.pt")):
                try:
                    st = path.stat()
                except FileNotFoundError:
                    continue
                if seen.get(path) == st.st_ino:
                    continue
                n = len(list(dst_dir.glob(f"{path.stem}-*.pt")))
                target = dst_dir / f"{path.stem}-{n:04d}.pt"
                try:
                    os.link(path, target)
                except FileNotFoundError:
                    continue
                seen[path] = st.st_ino
        time.sleep(poll_s)


def records(pairs: list[str]) -> pd.DataFrame:
    """``label=path.jsonl`` pairs -> one frame of test episodes with a ``run`` column (the label)."""
    frames = []
    for pair in pairs:
        label, _, path = pair.partition("=")
        frame = pd.read_json(path, lines=True, precise_float=True)  # the default is not round-trip exact
        frame.insert(0, "run", label)
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def plot(folder: Path, out: Path) -> list[Path]:
    """The figures of docs/flyer.md from ``folder``'s ``test_episodes.csv`` and ``probe-*.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    episodes = pd.read_csv(folder / "test_episodes.csv")
    runs = list(dict.fromkeys(episodes["run"]))
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for run in runs:
        e = episodes[episodes["run"] == run]
        label = f"{run} (seed {int(e['seed'].iloc[0])})" if e["seed"].nunique() == 1 else run
        for seed, es in e.groupby("seed"):
            name = label if e["seed"].nunique() == 1 else f"{run} s{seed}"
            axes[0].plot(es["learning_time"], es["return"], ".-", ms=3, lw=0.8, label=name)
            axes[1].plot(es["learning_time"], es["steps"], ".-", ms=3, lw=0.8, label=name)
    axes[0].axhline(-10.0, color="k", lw=0.5, ls=":")
    axes[0].set_ylabel("test return")
    axes[0].set_ylim(-60, 0)
    axes[1].set_ylabel("test episode steps")
    axes[1].set_xlabel("learning time (s)")
    axes[0].legend(fontsize=6, ncol=3)
    fig.tight_layout()
    written.append(out / "flyer-collapse-tests.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    probes = {p.stem.removeprefix("probe-"): pd.read_csv(p) for p in sorted(folder.glob("probe-*.csv"))}
    if not probes:
        return written
    for frame in probes.values():  # the spin action's margin over the best other option at the test start
        others = [
            c for c in frame.columns if c.startswith("start_q_") and c not in ("start_q_a6", "start_q_max")
        ]
        frame["start_spin_margin"] = frame["start_q_a6"] - frame[others].max(axis=1)
    panels = [
        ("start_q_max", "max Q at the test start"),
        ("start_spin_margin", "Q(start, (0.1, -0.1)) - best other option"),
        ("edge_q_max", "max Q at x = -0.98 (edge)"),
        ("outside_q_max", "max Q at x = -1.02 (outside)"),
        ("spin_exit_q_max", "max Q at the spin's exit state"),
        ("td_y_exit_mean", "mean TD target, exit transitions"),
        ("td_y_inside_mean", "mean TD target, other transitions"),
        ("exit_share_recent", "exit share, newest 10 000 rows"),
        ("td_abs_err", "mean |Q(s,a) - y| on the sample"),
    ]
    fig, axes = plt.subplots(3, 3, figsize=(12, 9), sharex=True)
    for ax, (column, title) in zip(axes.flat, panels, strict=True):
        for name, frame in probes.items():
            for seed, fs in frame.groupby("seed"):
                if column in fs:
                    tag = name if frame["seed"].nunique() == 1 else f"{name} s{seed}"
                    ax.plot(fs["learning_steps"], fs[column], ".-", ms=2, lw=0.8, label=tag)
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("learning steps", fontsize=8)
    fig.tight_layout()
    written.append(out / "flyer-collapse-probe.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


STATE_NAMES = ("x", "y", "theta", "x_dot", "y_dot", "theta_dot")


def top_targets(paths: list[Path], n: int = 6, overrides: list[str] | None = None) -> pd.DataFrame:
    """Where the largest bootstrapped values are: per checkpoint, the ``n`` replay rows with the largest
    max Q'(s', .) (target networks), their next states, and the share of rows whose max Q'(s') or V(s)
    is positive (impossible for true values: every flyer reward is <= 0)."""
    import numpy as np
    import torch

    from lqrrepro.analysis.probe import _value, left_area
    from lqrrepro.envs import make_task
    from lqrrepro.learn.variants import parse_variant
    from lqrrepro.recipe import load_recipe

    task = make_task(load_recipe("paper", overrides or []), "flyer")  # the runs' features
    rows = []
    for path in paths:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        replay, variant = ckpt["replay"], parse_variant(ckpt["variant"])
        next_obs, obs = replay["next_obs"].double().numpy(), replay["obs"].double().numpy()
        q_next = _value(ckpt["learner"], variant, task, next_obs, "target")
        v_obs = _value(ckpt["learner"], variant, task, obs, "online")
        for rank, i in enumerate(np.argsort(-q_next)[:n]):
            rows.append({
                "snapshot": path.name, "variant": variant.name, "seed": int(ckpt["seed"]),
                "learning_steps": int(ckpt["learning_steps"]), "rank": rank, "row": int(i),
                "q_next": float(q_next[i]), "reward": float(replay["reward"][i]),
                **{f"next_{k}": float(next_obs[i, j]) for j, k in enumerate(STATE_NAMES)},
                "next_left_area": bool(left_area(task, next_obs[i : i + 1])[0]),
                "share_q_next_positive": float((q_next > 0).mean()),
                "share_v_positive": float((v_obs > 0).mean()),
            })  # fmt: skip
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("watch", help="hard-link every new checkpoint version")
    w.add_argument("dirs", nargs="+", type=Path)
    w.add_argument(
        "--into", nargs="+", type=Path, required=True, help="one snapshot folder per watched folder"
    )
    w.add_argument("--poll", type=float, default=5.0)
    w.add_argument("--stop-after", type=float, default=0.0, help="seconds (0: forever)")
    e = sub.add_parser("eval", help="probe every snapshot of a folder, write one CSV")
    e.add_argument("snapdir", type=Path)
    e.add_argument("--out", type=Path, required=True)
    e.add_argument("--recipe", default="paper")
    e.add_argument("--set", dest="overrides", action="append", default=[])
    e.add_argument("--sample", type=int, default=4096, help="replay transitions for the TD-target statistics")
    e.add_argument("--every", type=int, default=1, help="probe every n-th snapshot")
    r = sub.add_parser("records", help="test-episode records of runs (label=path.jsonl) as one CSV")
    r.add_argument("pairs", nargs="+")
    r.add_argument("--out", type=Path, required=True)
    pl = sub.add_parser("plot", help="the write-up's figures from a results folder")
    pl.add_argument("folder", type=Path)
    pl.add_argument("--out", type=Path, required=True)
    rc = sub.add_parser("recipe", help="the recipe content and run keys of a run, as JSON")
    rc.add_argument("variant")
    rc.add_argument("--seeds", default="0")
    rc.add_argument("--recipe", default="paper")
    rc.add_argument("--set", dest="overrides", action="append", default=[])
    rc.add_argument("--out", type=Path, required=True)
    tp = sub.add_parser("top", help="the replay rows with the largest bootstrapped values, per snapshot")
    tp.add_argument("snapshots", nargs="+", type=Path)
    tp.add_argument("--out", type=Path, required=True)
    tp.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args(argv)
    if args.cmd == "top":
        frame = top_targets(args.snapshots, overrides=args.overrides)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(args.out, index=False)
        print(f"{len(frame)} rows -> {args.out}")
        return 0
    if args.cmd == "recipe":
        import json

        from lqrrepro.recipe import load_recipe
        from lqrrepro.store.sweep import parse_seeds

        rec = load_recipe(args.recipe, args.overrides)
        seeds = list(parse_seeds(args.seeds))
        doc = {
            "recipe": args.recipe,
            "overrides": args.overrides,
            "run_keys": {str(s): rec.run_key(args.variant, "flyer", s) for s in seeds},
            "content": rec.run_content(args.variant, "flyer"),
        }
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        print(args.out)
        return 0
    if args.cmd == "records":
        frame = records(args.pairs)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(args.out, index=False)
        print(f"{len(frame)} test episodes -> {args.out}")
        return 0
    if args.cmd == "plot":
        for path in plot(args.folder, args.out):
            print(path)
        return 0
    if args.cmd == "watch":
        if len(args.dirs) != len(args.into):
            print("Error: give one --into folder per watched folder", file=sys.stderr)
            return 2
        watch(args.dirs, args.into, args.poll, args.stop_after)
        return 0
    from lqrrepro.analysis.probe import probe_folder

    rows = probe_folder(args.snapdir, args.recipe, args.overrides, sample=args.sample, every=args.every)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows.to_csv(args.out, index=False)
    print(f"{len(rows)} rows -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
