"""When the flyer's DDPG capture runs rise: the campaign's runs made again with every test traced.

The campaign keeps every 10th test's trace while a run is in its database and only the last one in its
export, so whether the tests that date a capture run's rise are the ones that reach the capture box (where
the LQR takes over) cannot be read from it. A run's length decides only where it stops, so the same seeds
run to just past their campaign rise give the campaign's tests bit for bit (checked below), each traced:

    # 1. DDPG-LQR on the flyer, each seed to just past its campaign rise (seed 2: 2072 s; seeds 0 and 1:
    #    3981 and 4649 s), every test traced (make flyer-capture-rise)
    lqrrepro run DDPG-LQR flyer --seeds 2 --steps 42000 --set protocol.trace_every=1 \
        --out R/DDPG-LQR-s2.jsonl --quiet
    lqrrepro run DDPG-LQR flyer --seeds 0-1 --steps 94000 --set protocol.trace_every=1 \
        --out R/DDPG-LQR-s01.jsonl --quiet
    lqrrepro run DDPG-LQR-LD flyer --seeds 0,2 --steps 72000 --set protocol.trace_every=1 \
        --out R/DDPG-LQR-LD-s02.jsonl --quiet   # its seeds that rose: 3522 and 2634 s
    # 2. per test: did it enter the box, at which step, where did it end; the bit check against the
    #    campaign's export -> results/flyer-capture-rise/<variant>.{csv,json}, one call per variant
    python bench/capture_rise.py table R/DDPG-LQR-s2.jsonl R/DDPG-LQR-s01.jsonl \
        --campaign results/paper-seeds0-4 --out results/flyer-capture-rise
    # 3. docs/flyer.md's table from those files alone (make flyer-capture-rise-page)
    python bench/capture_rise.py page results/flyer-capture-rise

The box is read by ``lqrrepro.analysis.capture.capture_entries`` (``every_test``), the rise by
``lqrrepro.analysis.stats.run_summaries`` with the recipe's rule; this script reads and writes files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ENV = "flyer"


def _records(paths: list[Path]):  # noqa: ANN202 (pandas is imported late: --help stays fast)
    """The test records of ``run --out`` files: a rerun into the same file appends its tests again."""
    import pandas as pd

    # read_json's default float parser is not round-trip exact
    records = pd.concat([pd.read_json(p, lines=True, precise_float=True) for p in paths], ignore_index=True)
    return records.drop_duplicates(["seed", "test_index"], keep="last").sort_values(["seed", "test_index"])


def _traces(paths: list[Path]) -> dict[tuple[int, int], dict]:
    """(seed, test index) -> the trace, from the ``.traces.jsonl`` beside each ``run --out`` file."""
    out = {}
    for path in paths:
        for line in path.with_suffix(".traces.jsonl").read_text().splitlines():
            t = json.loads(line)
            out[int(t["seed"]), int(t["test_index"])] = {k: t[k] for k in ("obs", "action", "reward")}
    return out


def table(records_paths: list[Path], campaign: Path, out: Path) -> Path:
    """Per test of each seed of ``records_paths`` (``run --out`` with every test traced): entered the box,
    at which step, the last state's distance in half-widths, and whether the campaign's test of the same
    index and learning step has the same return, bit for bit. Writes ``<variant>.csv`` and a summary
    ``<variant>.json`` (the commit, the bit check, each seed's rise and its three tests) under ``out``."""
    import lqrrepro  # noqa: F401, I001  (its kernel pin before NumPy and torch)
    import pandas as pd

    from lqrrepro.analysis.capture import capture_entries
    from lqrrepro.analysis.stats import rise_rule, run_summaries
    from lqrrepro.analysis.table import run_length_s
    from lqrrepro.provenance import collect
    from lqrrepro.recipe import load_recipe
    from lqrrepro.store.frames import read_export, traces_long

    recipe = load_recipe("paper")
    records = _records(records_paths)
    (variant,) = set(records["variant"])
    rows = [(s, variant, ENV, s, i, json.dumps(t)) for (s, i), t in sorted(_traces(records_paths).items())]
    seeds = sorted(set(records["seed"]))
    runs = pd.DataFrame({"run_id": seeds, "grid_point": [None] * len(seeds)})
    entries = capture_entries(traces_long(rows), runs, recipe, every_test=True)
    tests = records.merge(
        entries[["seed", "test_index", "entered_at", "share_inside", "last_distance"]],
        on=["seed", "test_index"], how="left", validate="one_to_one",
    )  # fmt: skip

    _, exported = read_export(campaign)
    keys = {s: recipe.run_key(variant, ENV, s) for s in seeds}
    theirs = exported[exported["run_key"].isin(keys.values())]
    theirs = theirs.assign(seed=theirs["run_key"].map({k: s for s, k in keys.items()}))
    tests = tests.merge(
        theirs[["seed", "test_index", "learning_steps", "return"]].rename(columns={"return": "campaign"}),
        on=["seed", "test_index", "learning_steps"], how="left",
    )  # fmt: skip
    tests["identical"] = tests["return"] == tests["campaign"]

    rule, length = {ENV: rise_rule(recipe, ENV)}, {ENV: run_length_s(recipe, ENV)}
    mine = run_summaries(tests.assign(run_id=tests["seed"], env=ENV), rule, length).set_index("seed")
    published = run_summaries(theirs.assign(env=ENV), rule, length).set_index("seed")
    summary = []
    for s in seeds:
        g = tests[tests["seed"] == s]
        rise, censored = float(mine.loc[s, "rise"]), bool(mine.loc[s, "censored"])
        dating = g[g["learning_time"] <= rise].tail(3) if not censored else g.iloc[0:0]
        before = g[g["learning_time"] < float(dating["learning_time"].min())] if len(dating) else g
        entered = g[g["entered_at"] >= 0]
        summary.append({
            "seed": int(s), "run_key": keys[s], "stopped_at_steps": int(g["learning_steps"].max()),
            "rise": rise, "censored": censored,
            "campaign_rise": float(published.loc[s, "rise"]),
            "tests": len(g), "compared": int(g["campaign"].notna().sum()),
            "identical": int(g["identical"].sum()),
            "first_entered_at_s": float(entered["learning_time"].min()) if len(entered) else None,
            "before_rise": len(before), "before_rise_entered": int((before["entered_at"] >= 0).sum()),
            "rise_tests": dating["test_index"].astype(int).tolist(),
            "rise_tests_entered": int((dating["entered_at"] >= 0).sum()),
            "rise_tests_entry_step": dating["entered_at"].astype(int).tolist(),
            "rise_tests_return": dating["return"].tolist(),
            "median_steps_before_rise": float(before["steps"].median()) if len(before) else None,
        })  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    columns = ["seed", "test_index", "learning_steps", "learning_time", "return", "steps", "entered_at",
               "share_inside", "last_distance", "campaign", "identical"]  # fmt: skip
    tests[columns].to_csv(out / f"{variant}.csv", index=False)
    meta = {
        "variant": variant, "env": ENV, "recipe": "paper", "overrides": ["protocol.trace_every=1"],
        "threshold": rule[ENV].threshold, "full_length": recipe.task(ENV).steps_per_episode,
        "git_commit": collect("cpu").git_commit,
        "campaign": str(campaign), "seeds": summary,
    }  # fmt: skip
    path = out / f"{variant}.json"
    path.write_text(json.dumps(meta, indent=1) + "\n")
    return path


def page(folder: Path) -> str:
    """docs/flyer.md's table: one row per seed of each ``<variant>.json`` under ``folder``."""
    head = ["variant", "seed", "rise (s), campaign", "rise (s), rerun", "tests bit-identical",
            "tests before the rise", "of them in the box", "median steps before the rise",
            "the 3 tests dating the rise: in the box", "their entry steps", "their returns"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    metas = [json.loads(p.read_text()) for p in folder.glob("*.json")]
    metas.sort(key=lambda m: m["variant"].split("-"))  # a variant before its -LD twin
    for m in metas:
        for s in m["seeds"]:
            rise = "never" if s["censored"] else f"{s['rise']:.0f}"
            lines.append("| " + " | ".join([
                m["variant"], str(s["seed"]), f"{s['campaign_rise']:.0f}", rise,
                f"{s['identical']} of {s['compared']}", str(s["before_rise"]), str(s["before_rise_entered"]),
                f"{s['median_steps_before_rise']:.0f}" if s["median_steps_before_rise"] is not None else "-",
                f"{s['rise_tests_entered']} of {len(s['rise_tests'])}",
                ", ".join(str(x) for x in s["rise_tests_entry_step"]) or "-",
                ", ".join(f"{x:.2f}" for x in s["rise_tests_return"]) or "-",
            ]) + " |")  # fmt: skip
    lines += ["", *_every_test(folder, metas)]
    commits = sorted({m["git_commit"][:10] for m in metas})
    lines += [
        "",
        f"From `{folder}/` (`bench/capture_rise.py page`; tables written at commit {', '.join(commits)}, "
        "whose engine made the runs). Each seed of "
        "the campaign's run made again to just past its rise with every test traced "
        "(`--set protocol.trace_every=1`); tests bit-identical: those whose index and learning step the "
        "campaign's export has, with the same return to the last bit (the rerun's own last test, where it "
        "stops, is not compared). In the box: the test's state entered the flyer's capture box (where the "
        "LQR acts) at some step; entry step: the first such step (-1: never); 400 steps is a full episode, "
        "fewer a crash out of the area. The second table counts every traced test of each rerun, its own "
        "last included, against the recipe's threshold.",
    ]
    return "\n".join(lines)


def _every_test(folder: Path, metas: list[dict]) -> list[str]:
    """Over every traced test of each seed: the full-length tests over the threshold and how many of them
    reached the box; the median return of the full-length tests that did not, and of the short ones."""
    import pandas as pd

    head = ["variant", "seed", "traced tests", "full length", "full length over the threshold",
            "of them in the box", "full length outside the box: median return",
            "short (crashed out): median return"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m in metas:
        tests = pd.read_csv(folder / f"{m['variant']}.csv")
        for seed, g in tests.groupby("seed", sort=True):
            full = g["steps"] == m["full_length"]
            over, inside = full & (g["return"] > m["threshold"]), g["entered_at"] >= 0
            outside, short = g.loc[full & ~inside, "return"], g.loc[~full, "return"]
            lines.append("| " + " | ".join([
                m["variant"], str(seed), str(len(g)), str(int(full.sum())), str(int(over.sum())),
                str(int((over & inside).sum())), f"{outside.median():.1f}" if len(outside) else "-",
                f"{short.median():.1f}" if len(short) else "-",
            ]) + " |")  # fmt: skip
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table", help="per-test box entries and the bit check of run --out files")
    t.add_argument("records", type=Path, nargs="+")
    t.add_argument("--campaign", type=Path, required=True)
    t.add_argument("--out", type=Path, required=True)
    p = sub.add_parser("page", help="docs/flyer.md's table from the files of `table`")
    p.add_argument("folder", type=Path)
    args = parser.parse_args(argv)
    if args.cmd == "table":
        print(table(args.records, args.campaign, args.out))
    else:
        print(page(args.folder))
    return 0


if __name__ == "__main__":
    sys.exit(main())
