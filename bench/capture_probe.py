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
    # 3. docs/capture-hold.md's tables from those files alone (make capture-hold-page)
    python bench/capture_probe.py page results/capture-hold

The computations are ``lqrrepro.analysis.probe.capture_probe``'s; this script reads and writes files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

VARIANT, ENV, SEED = "DDPG-LQR", "pendulum", 0
OFFSETS = (-0.4, -0.3, -0.2, -0.09, 0.0, 0.05, 0.09, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4)
"angle errors (rad) of the rest states read: the box is |error| <= 0.1; the held runs rest at 0.28-0.34"


def probe(run_dir: Path, campaign: Path, out: Path, overrides: list[str]) -> None:
    import lqrrepro  # noqa: F401, I001  (its kernel pin before NumPy and torch)
    import pandas as pd
    import torch
    from lqrrepro.analysis.probe import capture_probe
    from lqrrepro.provenance import collect
    from lqrrepro.recipe import load_recipe

    recipe = load_recipe("paper", overrides)
    key = recipe.run_key(VARIANT, ENV, SEED)
    ckpt = torch.load(run_dir / "ckpt" / f"{key}.pt", map_location="cpu", weights_only=True)
    states, memory = capture_probe(ckpt, recipe, OFFSETS)
    records = pd.read_json(run_dir / "records.jsonl", lines=True)  # run --out appends: a rerun repeats tests
    records = records.drop_duplicates("test_index", keep="last").sort_values("test_index")
    published = pd.read_csv(campaign / "test_episodes.csv")
    theirs = published[published["run_key"] == key].sort_values("test_index")
    same = records.merge(theirs[["test_index", "return"]], on="test_index", suffixes=("", "_campaign"))
    memory.update(
        run_key=key, variant=VARIANT, env=ENV, seed=SEED, overrides=overrides, tests=len(records),
        campaign_tests=len(theirs),
        tests_identical_to_campaign=int((same["return"] == same["return_campaign"]).sum()),
        git_commit=collect("cpu").git_commit,
    )  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    states.to_csv(out / "states.csv", index=False)
    records[["test_index", "learning_time", "return", "steps"]].to_csv(out / "test_returns.csv", index=False)
    (out / "memory.json").write_text(json.dumps(memory, indent=1) + "\n")
    (out / "recipe.json").write_text(json.dumps(recipe.to_dict(), indent=1) + "\n")


def page(results: Path) -> str:
    """One section per probed run (each subdirectory of ``results``, by name)."""
    dirs = sorted(d for d in results.iterdir() if (d / "memory.json").is_file())
    return "\n".join(_section(d) for d in dirs)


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
    g = sub.add_parser("page", help="the page's tables from a results directory alone")
    g.add_argument("results", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "probe":
        probe(args.run_dir, args.campaign, args.out, args.overrides)
    else:
        sys.stdout.write(page(args.results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
