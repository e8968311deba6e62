"""Why the pendulum's DDPG-LQR holds short of the capture box: its critic read from the run's last checkpoint.

    # 1. the campaign's DDPG-LQR pendulum seed 0 again, keeping its checkpoint (make capture-hold), and
    #    the same seed with GRL's bootstrap through the sMDP pseudo-end
    lqrrepro run DDPG-LQR pendulum --seeds 0 --checkpoint-dir D/ckpt --out D/records.jsonl --quiet
    lqrrepro run DDPG-LQR pendulum --seeds 0 --set embedding.capture_terminal_absorbing=false \
        --checkpoint-dir B/ckpt --out B/records.jsonl --quiet
    # 2. the critic at rest states beside the box, the replay memory's targets, and the check that the
    #    run is the campaign's, bit for bit (where the campaign's export has it) -> results/capture-hold/*/
    python bench/capture_probe.py probe D --campaign results/paper-seeds0-4 \
        --out results/capture-hold/absorbing
    python bench/capture_probe.py probe B --campaign results/paper-seeds0-4 \
        --set embedding.capture_terminal_absorbing=false --out results/capture-hold/bootstrap
    # 3. the critic against the greedy policy's own return, over learning: plain DDPG and DDPG-LQR, seed 0,
    #    every checkpoint version kept (make capture-drift; bench/flyer_probe.py watch hard-links them)
    python bench/capture_probe.py drift R/DDPG R/DDPG-LQR --campaign results/paper-seeds0-4 \
        --out results/capture-hold/drift
    # 4. docs/capture-hold.md's tables from those files alone (make capture-hold-page)
    python bench/capture_probe.py page results/capture-hold

The computations are ``lqrrepro.analysis.probe.capture_probe``'s; this script reads and writes files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

VARIANT, ENV, SEED = "DDPG-LQR", "pendulum", 0
OFFSETS = (-0.4, -0.3, -0.2, -0.09, 0.0, 0.05, 0.09, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4)
"angle errors (rad) of the rest states read: the box is |error| <= 0.1; the held runs rest at 0.28-0.34"
HOLD = 0.3
"the rest offset (rad) the drift tables follow: seed 0's last test holds at 0.295 rad"


def _records(path: Path) -> pd.DataFrame:
    """A run's test records (``run --out``), one row per test: a rerun appends its tests again."""
    import pandas as pd

    records = pd.read_json(path, lines=True, precise_float=True)  # the default parser is not round-trip exact
    return records.drop_duplicates("test_index", keep="last").sort_values("test_index")


def _bit_check(records: pd.DataFrame, campaign: Path, key: str) -> dict[str, int]:
    """The run's test returns against the campaign's run of the same key: how many are bit-identical."""
    import pandas as pd

    published = pd.read_csv(campaign / "test_episodes.csv")
    theirs = published[published["run_key"] == key].sort_values("test_index")
    same = records.merge(theirs[["test_index", "return"]], on="test_index", suffixes=("", "_campaign"))
    identical = int((same["return"] == same["return_campaign"]).sum())
    return {"tests": len(records), "campaign_tests": len(theirs), "tests_identical_to_campaign": identical}


def drift(run_dirs: list[Path], campaign: Path, out: Path, every: int) -> None:
    """Each run's rest states (:func:`lqrrepro.analysis.probe.rest_values`) at every ``every``-th kept
    checkpoint version (``run_dir/snaps``) and at its last checkpoint -> ``out/<variant>.csv`` and
    ``out/<variant>.json`` (run key, commit, the bit check against the campaign)."""
    import lqrrepro  # noqa: F401, I001  (its kernel pin before NumPy and torch)
    import pandas as pd
    import torch
    from lqrrepro.analysis.probe import rest_values
    from lqrrepro.envs import make_task
    from lqrrepro.provenance import collect
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe("paper")
    out.mkdir(parents=True, exist_ok=True)
    for run_dir in run_dirs:
        (final,) = sorted((run_dir / "ckpt").glob("*.pt"))
        snaps = sorted((run_dir / "snaps").glob("*.pt"))
        frames = []
        for path in [*snaps[::every], final]:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
            task = make_task(recipe, ckpt["env"])
            states = rest_values(ckpt, recipe, OFFSETS)
            states.insert(0, "learning_time", ckpt["learning_steps"] * task.control_step)
            states.insert(0, "learning_steps", int(ckpt["learning_steps"]))
            last = ckpt.get("last_trace")
            states["last_test_return"] = float(last["return"]) if last is not None else float("nan")
            frames.append(states)
        frame = pd.concat(frames, ignore_index=True).drop_duplicates(
            ["learning_steps", "offset"], keep="last"
        )
        variant, key = ckpt["variant"], final.stem
        assert key == recipe.run_key(variant, ckpt["env"], int(ckpt["seed"])), (key, variant)
        meta = {"variant": variant, "env": ckpt["env"], "seed": int(ckpt["seed"]), "run_key": key,
                "git_commit": collect("cpu").git_commit, "snapshots": len(snaps), "every": every,
                **_bit_check(_records(run_dir / "records.jsonl"), campaign, key)}  # fmt: skip
        frame.to_csv(out / f"{variant}.csv", index=False)
        (out / f"{variant}.json").write_text(json.dumps(meta, indent=1) + "\n")


def probe(run_dir: Path, campaign: Path, out: Path, overrides: list[str]) -> None:
    import lqrrepro  # noqa: F401, I001  (its kernel pin before NumPy and torch)
    import torch
    from lqrrepro.analysis.probe import capture_probe
    from lqrrepro.provenance import collect
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe("paper", overrides)
    key = recipe.run_key(VARIANT, ENV, SEED)
    ckpt = torch.load(run_dir / "ckpt" / f"{key}.pt", map_location="cpu", weights_only=True)
    states, memory = capture_probe(ckpt, recipe, OFFSETS)
    records = _records(run_dir / "records.jsonl")
    memory.update(
        run_key=key, variant=VARIANT, env=ENV, seed=SEED, overrides=overrides,
        **_bit_check(records, campaign, key), git_commit=collect("cpu").git_commit,
    )  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    states.to_csv(out / "states.csv", index=False)
    records[["test_index", "learning_time", "return", "steps"]].to_csv(out / "test_returns.csv", index=False)
    (out / "memory.json").write_text(json.dumps(memory, indent=1) + "\n")
    (out / "recipe.json").write_text(json.dumps(recipe.to_dict(), indent=1) + "\n")


def page(results: Path) -> str:
    """One section per probed run (each subdirectory of ``results`` with a memory.json, by name), then
    the drift section where ``results/drift`` exists."""
    dirs = sorted(d for d in results.iterdir() if (d / "memory.json").is_file())
    sections = [_section(d) for d in dirs]
    if (results / "drift").is_dir():
        sections.append(_drift_section(results / "drift"))
    return "\n".join(sections)


def _drift_section(drift_dir: Path) -> str:
    """The critic's Q(s, mu(s)) at rest states against the greedy closed loop's return G there: at the
    runs' last checkpoints, and over learning at the hold's offset."""
    import pandas as pd

    metas = sorted((json.loads(p.read_text()) for p in drift_dir.glob("*.json")), key=lambda m: m["variant"])
    runs = {m["variant"]: (pd.read_csv(drift_dir / f"{m['variant']}.csv"), m) for m in metas}
    names = list(runs)
    sources = "; ".join(
        f"{v} {m['env']} seed {m['seed']}, run key `{m['run_key']}`, {m['snapshots']} checkpoint versions, "
        f"{m['tests_identical_to_campaign']} of its {m['tests']} test returns bit-identical to the campaign's"
        for v, (_, m) in runs.items()
    )
    commits = sorted({m["git_commit"][:10] for _, m in runs.values()})
    lines = [
        "#### The critic against the policy's own return",
        "",
        f"From `{drift_dir}/` ({sources}; probed at commit {', '.join(commits)}). G is what the greedy "
        "closed loop earns from the rest state: the discounted, scaled return of mu(s) (and, for a "
        "capture run, the LQR inside the box) over 1000 steps, the quantity Q(s, mu(s)) estimates; Q - G "
        "is the critic's excess. At the last checkpoint:",
        "",
        "| angle error (rad) | "
        + " | ".join(f"{v}: Q | {v}: G | {v}: Q - G | {v}: comes to rest at" for v in names)
        + " |",
        "|---:|" + "---:|---:|---:|---:|" * len(names),
    ]
    finals = {
        v: f[f["learning_steps"] == f["learning_steps"].max()].set_index("offset")
        for v, (f, _) in runs.items()
    }
    for offset in finals[names[0]].index:
        cells = []
        for v in names:
            r = finals[v].loc[offset]
            cells.append(f"{r.q_mu:+.3f} | {r.closed_loop:+.3f} | {r.q_excess:+.3f} | {r.final_offset:+.3f}")
        lines.append(f"| {offset:+.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Over learning, at rest upright and {HOLD} rad past it (one in {metas[0]['every']} checkpoint "
        "versions and the last; the last test is the run's latest test return before the checkpoint):",
        "",
        f"| run | learning time (s) | Q at 0 | G at 0 | Q at {HOLD} | G at {HOLD} | last test |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for v, (frame, _) in runs.items():
        for t, at in frame.groupby("learning_time", sort=True):
            up, hold = (at[at["offset"].round(6) == d].iloc[0] for d in (0.0, HOLD))
            lines.append(f"| {v} | {t:.0f} | {up.q_mu:+.3f} | {up.closed_loop:+.3f} | {hold.q_mu:+.3f} | "
                         f"{hold.closed_loop:+.3f} | {up.last_test_return:.1f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _section(results: Path) -> str:
    import pandas as pd

    states = pd.read_csv(results / "states.csv")
    m = json.loads((results / "memory.json").read_text())
    point = ", ".join(f"`{o}`" for o in m["overrides"]) or "the recipe's own point"
    if m["campaign_tests"]:
        check = (f"{m['tests_identical_to_campaign']} of its {m['tests']} test returns are bit-identical to "
                 "the campaign's run of the same key")  # fmt: skip
    else:
        check = "the campaign's export does not hold this run key yet"
    lines = [
        f"#### {point}",
        "",
        f"From `{results}/` (the run {m['variant']} {m['env']} seed {m['seed']}, run key `{m['run_key']}`, "
        f"probed at commit {m['git_commit'][:10]}; {check}).",
        "",
        f"Its last test ends at {m['last_test_return']:.1f}, at rest {m['last_test_final_offset']:.3f} rad "
        f"from upright ({'inside' if m['last_test_final_in_box'] else 'outside'} the box), where the critic "
        f"says Q = {m['last_test_final_q']:+.3f}.",
        "",
        "| angle error (rad) | in the box | mu(s) (V) | Q(s, mu(s)) | target max Q'(s, mu'(s)) |",
        "|---:|---|---:|---:|---:|",
    ]
    for r in states.itertuples(index=False):
        lines.append(f"| {r.offset:+.2f} | {'yes' if r.in_box else 'no'} | {r.mu:+.3f} | {r.q_mu:+.3f} | "
                     f"{r.target_value:+.3f} |")  # fmt: skip
    lines += [
        "",
        f"The replay memory at the end ({m['rows']} rows, {m['learning_steps']} learning steps); the largest "
        f"stored reward is {m['reward_max']:.3f}, so every true Q is below 0:",
        "",
        "| rows | count | absorbing | mean steps | mean scaled reward | mean TD target | mean Q(s, a) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    labels = (("capture_end", "entered the box, still inside at the episode's end"),
              ("capture_left", "entered the box and left it"),
              ("outside_at_rest", "one step outside the box, at rest near it: the hold"))  # fmt: skip
    for tag, label in labels:
        lines.append(f"| {label} | {m[f'{tag}_rows']} | {m[f'{tag}_absorbing_mean']:.0%} | "
                     f"{m[f'{tag}_steps_mean']:.1f} | {m[f'{tag}_scaled_reward_mean']:+.3f} | "
                     f"{m[f'{tag}_target_mean']:+.3f} | {m[f'{tag}_q_mean']:+.3f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("probe", help="read the run's checkpoint and records; write the results directory")
    p.add_argument("run_dir", type=Path, help="the directory with ckpt/ and records.jsonl")
    p.add_argument("--campaign", type=Path, required=True, help="the campaign's export, for the bit check")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[], help="the run's recipe overrides")
    d = sub.add_parser("drift", help="rest states at every kept checkpoint version of each run")
    d.add_argument("run_dirs", type=Path, nargs="+", help="directories with ckpt/, snaps/ and records.jsonl")
    d.add_argument("--campaign", type=Path, required=True, help="the campaign's export, for the bit check")
    d.add_argument("--out", type=Path, required=True)
    d.add_argument("--every", type=int, default=1, help="probe every n-th checkpoint version")
    g = sub.add_parser("page", help="the page's tables from a results directory alone")
    g.add_argument("results", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "probe":
        probe(args.run_dir, args.campaign, args.out, args.overrides)
    elif args.cmd == "drift":
        drift(args.run_dirs, args.campaign, args.out, args.every)
    else:
        sys.stdout.write(page(args.results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
