"""Watch the flyer's learners while ``lqrrepro run ... --checkpoint-dir D`` trains, without touching them.

Two steps, both offline with respect to the learner (issue 14):

    # 1. keep every version of the checkpoints a run writes (hard links: the writer renames a new file
    #    over the old one, so a link keeps the old version at no cost)
    python bench/flyer_probe.py watch /tmp/fc/dqnia-s0/ckpt --into /tmp/fc/dqnia-s0/snaps

    # 2. evaluate every kept version: Q at fixed states, TD-target scale, exit share of the replay memory
    python bench/flyer_probe.py eval /tmp/fc/dqnia-s0/snaps --out results/flyer-collapse/probe-dqnia-s0.csv

The checkpoints are read with ``torch.load`` exactly as ``train_cohort`` resumes them; nothing here
imports the cohort loop's private state. ``lqrrepro.analysis.probe`` holds the computations.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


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
    args = parser.parse_args(argv)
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
