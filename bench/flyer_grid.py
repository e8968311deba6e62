"""The flyer-collapse grid of docs/flyer.md, from the committed exports alone (no database, no rerun).

Each folder under ``results/flyer-collapse/`` named ``grid-*`` is one ``lqrrepro export`` with a
``points.json`` that names its grid points: ``{"<variant>|<grid_point or ''>": "<label>"}``. Prints one
markdown row per run (seed) and writes the figure of test returns over learning time, one panel per point:

    python bench/flyer_grid.py results/flyer-collapse --figure docs/figures/flyer-collapse-grid.png \
        --probe-figure docs/figures/flyer-collapse-grid-probe.png

Columns: how far the run got (learning time), its best full-length (400-step) test return, and its last
10 % of test episodes *by learning time* (the table's end-performance window of the run so far): their
mean return and the share that flew the full 400 steps. A collapsed run ends in short crashes (share 0).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

FULL_STEPS = 400
"the flyer's episode length: a test that lasts it did not leave the area"


def load_grid(folder: Path) -> pd.DataFrame:
    """Every test episode of every ``grid-*`` export under ``folder``, with its ``point`` and ``export``."""
    frames = []
    for export in sorted(folder.glob("grid-*")):
        labels = json.loads((export / "points.json").read_text())
        runs = pd.read_csv(export / "runs.csv")
        runs["grid_point"] = runs["grid_point"].astype(object).where(runs["grid_point"].notna(), "")
        keys = zip(runs["variant"], runs["grid_point"], strict=True)
        runs["point"] = [labels.get(f"{v}|{g}") for v, g in keys]
        runs = runs.dropna(subset=["point"])
        eps = pd.read_csv(export / "test_episodes.csv")
        eps = eps.merge(runs[["run_id", "point"]], on="run_id")
        eps["export"] = export.name
        frames.append(eps)
    return pd.concat(frames, ignore_index=True)


def run_summary(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (point, seed): learning time reached, best full-length return, last-10 % tests."""
    rows = []
    for (point, seed), e in episodes.groupby(["point", "seed"], sort=False):
        e = e.sort_values("test_index")
        reached = float(e["learning_time"].max())
        last = e[e["learning_time"] >= 0.9 * reached]
        full = e[e["steps"] >= FULL_STEPS]
        rows.append({
            "point": point, "seed": int(seed), "learning_time_s": reached, "tests": len(e),
            "best_full_length_return": float(full["return"].max()) if len(full) else float("nan"),
            "last10_mean_return": float(last["return"].mean()),
            "last10_full_length_share": float((last["steps"] >= FULL_STEPS).mean()),
        })  # fmt: skip
    return pd.DataFrame(rows)


def markdown(summary: pd.DataFrame) -> str:
    lines = [
        "| point | seed | learning time reached (s) | best full-length test | last 10 %: mean return | "
        "last 10 %: full-length share |",
        "|---|---|---|---|---|---|",
    ]
    for r in summary.itertuples():
        lines.append(
            f"| {r.point} | {r.seed} | {r.learning_time_s:.0f} | {r.best_full_length_return:.2f} | "
            f"{r.last10_mean_return:.2f} | {r.last10_full_length_share:.0%} |"
        )
    return "\n".join(lines)


def figure(episodes: pd.DataFrame, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = list(dict.fromkeys(episodes["point"]))
    fig, axes = plt.subplots(len(points), 1, figsize=(9, 2.2 * len(points)), sharex=True, squeeze=False)
    for ax, point in zip(axes[:, 0], points, strict=True):
        for seed, e in episodes[episodes["point"] == point].groupby("seed"):
            e = e.sort_values("test_index")
            line = ax.plot(e["learning_time"], e["return"], "-", lw=0.7, label=f"seed {seed}")[0]
            crash = e[e["steps"] < FULL_STEPS]
            ax.plot(crash["learning_time"], crash["return"], "x", ms=2.5, color=line.get_color())
        ax.axhline(-10.0, color="k", lw=0.5, ls=":")
        ax.set_ylim(-40, 0)
        ax.set_title(point, fontsize=8)
        ax.set_ylabel("test return", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=6, loc="lower left")
    axes[-1, 0].set_xlabel("learning time (s); x: a test that left the area before 400 steps", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


PROBE_PANELS = (
    ("start_q_max", "max Q at the test start"),
    ("td_y_inside_mean", "mean TD target, transitions that stay inside"),
    ("td_y_exit_mean", "mean TD target, transitions that leave the area"),
)
"what the probe figure shows: every true value is <= 0 (every flyer reward is), so > 0 is overestimation"


def probe_figure(folder: Path, out: Path) -> Path | None:
    """Q at the test start and the TD targets' scale over learning, from each export's ``probe-*.csv``
    (``bench/flyer_probe.py eval`` of the runs' kept checkpoints), one line per point and seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    probes = []
    for export in sorted(folder.glob("grid-*")):
        labels = (
            json.loads((export / "probe-labels.json").read_text())
            if (export / "probe-labels.json").exists()
            else {}
        )
        for path in sorted(export.glob("probe-*.csv")):
            frame = pd.read_csv(path).copy()
            frame = frame.assign(point=labels.get(path.stem.removeprefix("probe-"), path.stem))
            probes.append(frame)
    if not probes:
        return None
    frame = pd.concat(probes, ignore_index=True)
    fig, axes = plt.subplots(1, len(PROBE_PANELS), figsize=(13, 3.6), squeeze=False)
    colors = {p: plt.cm.tab10(i % 10) for i, p in enumerate(dict.fromkeys(frame["point"]))}
    styles = ("-", "--", ":")  # seed 0, 1, 2: one colour per point, one line style per seed
    for ax, (column, title) in zip(axes[0], PROBE_PANELS, strict=True):
        for (point, seed), f in frame.groupby(["point", "seed"], sort=False):
            f = f.sort_values("learning_steps")
            ax.plot(
                f["learning_steps"], f[column], marker=".", ls=styles[int(seed) % 3], ms=3, lw=0.9,
                color=colors[point], label=f"{point} s{seed}",
            )  # fmt: skip
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(title, fontsize=8)
        ax.set_xlabel("learning steps", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=5)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("folder", type=Path)
    parser.add_argument("--figure", type=Path)
    parser.add_argument("--probe-figure", type=Path)
    args = parser.parse_args(argv)
    episodes = load_grid(args.folder)
    print(markdown(run_summary(episodes)))
    if args.figure:
        figure(episodes, args.figure)
    if args.probe_figure:
        probe_figure(args.folder, args.probe_figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
