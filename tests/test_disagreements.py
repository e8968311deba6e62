"""The page's disagreements (issue 21, item 5): every cell ``compare`` finds inconsistent, joined with its
hand-written entry in docs/disagreements.toml; the file's bad entries refused with one line each."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from test_thresholds import TRUE, episodes, published_at

from lqrrepro.analysis.compare import compare_cells
from lqrrepro.analysis.reproduction import (
    NOT_EXAMINED,
    Explanation,
    _anchor,
    cell_p_values,
    disagreements,
    end_tests,
    open_questions,
    parse_explanations,
    render_page,
    reproduction,
    seed_spread,
)
from lqrrepro.analysis.stats import AnalysisError, holm_adjusted, lag1_autocorrelation, welch_p
from lqrrepro.analysis.table import table_spec
from lqrrepro.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def spec():
    return table_spec(load_recipe("paper"))


def _inconsistent(rep) -> set[tuple[str, str, str]]:
    c = compare_cells(rep.cells, rep.published)
    c = c[c["verdict"] == "no"]
    return set(zip(c["variant"], c["env"], c["metric"], strict=True))


def test_every_inconsistent_cell_is_listed_with_its_entry_or_as_not_yet_examined(spec) -> None:
    note = Explanation(
        "DQN", "pendulum", "rise", "open", "the rise threshold", "#thresholds",
        "(Part 1, seeds 0-2.) Fit it. (Session 3, a grid:) it moved (Part 2 of the grid) alone.",
    )  # fmt: skip
    rep = reproduction(
        episodes(), spec, published_at(TRUE, 0.01), range(5), resamples=20, explanations=[note]
    )
    bad = _inconsistent(rep)
    assert ("DQN", "pendulum", "rise") in bad and len(bad) >= 2  # the published rises were made at -900
    d = disagreements(rep)
    assert set(zip(d["variant"], d["env"], d["metric"], strict=True)) == bad
    status = d.set_index(["variant", "env", "metric"])["status"]
    assert status[("DQN", "pendulum", "rise")] == "open"
    assert (status.drop(("DQN", "pendulum", "rise")) == NOT_EXAMINED).all()
    # ours rise at -1000, earlier than at the paper's -900: faster
    assert set(d.loc[d["metric"] == "rise", "direction"]) == {"faster"}
    page = render_page(rep, source="`test/`")
    section = page.split("## Disagreements, explained or open")[1].split("## ")[0]
    row = next(
        line for line in section.splitlines() if line.startswith("| pendulum swing-up | DQN | rise time")
    )
    anchor = "pendulum-swing-up-dqn-rise-time"
    assert "**open**" in row and f"the rise threshold ([record](#{anchor}), [evidence](#thresholds))" in row
    # the record: the whole note under a heading whose fragment the row links, one paragraph per dated
    # finding (a marker inside a sentence does not split it)
    record = page.split("### The record of each disagreement")[1].split("\n## ")[0]
    assert "#### pendulum swing-up, DQN, rise time" in record
    entry = record.split("#### pendulum swing-up, DQN, rise time")[1].split("####")[0]
    assert entry.strip().split("\n\n") == [
        "**open**: the rise threshold.", "(Part 1, seeds 0-2.) Fit it.",
        "(Session 3, a grid:) it moved (Part 2 of the grid) alone.", "Evidence: [#thresholds](#thresholds).",
    ]  # fmt: skip
    assert record.count("#### ") == 1  # the cells not yet examined have no note to record
    assert f"{len(bad)} of the " in page and f"0 explained, 1 open, {len(bad) - 1} {NOT_EXAMINED}." in page


def test_each_disagreement_carries_its_welch_p_and_the_holm_p_over_every_measured_cell(spec) -> None:
    rep = reproduction(episodes(), spec, published_at(TRUE, 0.01), range(5), resamples=20)
    p = cell_p_values(rep)
    cells = rep.comparison.cells
    measured = cells[cells["verdict"].isin(["yes", "no"]) & (cells["n_censored"] == 0)]
    assert len(p) == len(measured) >= 10  # every measured cell, not the disagreements only
    row = cells.set_index(["variant", "env", "metric"]).loc[("DQN", "pendulum", "rise")]
    by_cell = p.set_index(["variant", "env", "metric"])
    assert by_cell.loc[("DQN", "pendulum", "rise"), "welch_p"] == pytest.approx(
        welch_p(row["mean"], row["ci"], int(row["n"]), row["paper_mean"], row["paper_ci"], 20)
    )
    # Holm: the smallest p times the family's size, never below the raw p, never above 1
    assert np.nanmin(p["holm_p"]) == pytest.approx(
        min(1.0, np.nanmin(p["welch_p"]) * p["welch_p"].notna().sum())
    )
    assert (p["holm_p"] >= p["welch_p"]).all() and (p["holm_p"] <= 1).all()
    d = disagreements(rep).set_index(["variant", "env", "metric"])
    assert d.loc[("DQN", "pendulum", "rise"), "holm_p"] == by_cell.loc[("DQN", "pendulum", "rise"), "holm_p"]
    section = render_page(rep, source="`test/`").split("## Disagreements, explained or open")[1]
    beyond = int((d["holm_p"] <= 0.05).sum())
    assert (
        f"{beyond} of them differ from the paper's beyond chance over the {len(p)} measured cells" in section
    )


def test_holm_adjustment_by_hand() -> None:
    adjusted = holm_adjusted(np.array([0.04, 0.001, np.nan, 0.02, 0.5]))
    # sorted 0.001, 0.02, 0.04, 0.5 of m = 4: x4, x3, x2, x1, then non-decreasing
    assert adjusted[[1, 3, 0, 4]].tolist() == pytest.approx([0.004, 0.06, 0.08, 0.5])
    assert np.isnan(adjusted[2]) and holm_adjusted(np.array([])).size == 0


def test_an_entry_whose_cell_agrees_now_is_listed_as_no_longer_a_disagreement(spec) -> None:
    # published at the recipe's own threshold: no rise cell disagrees
    note = Explanation("DQN", "pendulum", "rise", "explained", "the threshold", "#x")
    rep = reproduction(episodes(), spec, published_at(-1000.0), range(5), resamples=20, explanations=[note])
    assert ("DQN", "pendulum", "rise") not in _inconsistent(rep)
    d = disagreements(rep)
    assert ("DQN", "pendulum", "rise") not in set(zip(d["variant"], d["env"], d["metric"], strict=True))
    page = render_page(rep, source="`test/`")
    assert "no longer a disagreement with the runs in now: DQN on the pendulum swing-up (rise time)." in page


def test_an_entry_whose_runs_were_withdrawn_is_listed_as_without_runs(spec) -> None:
    # the entry's cell has no runs in the export (DQN-LQR-LD's runs withdrawn after the -LD fix): it is not
    # "no longer a disagreement", which would say the redone runs agree
    eps = episodes()
    assert "DQN-LQR-LD" not in set(eps["variant"])
    note = Explanation("DQN-LQR-LD", "pendulum", "rise", "explained", "a fixed bug", "#x")
    rep = reproduction(eps, spec, published_at(-1000.0), range(5), resamples=20, explanations=[note])
    page = render_page(rep, source="`test/`")
    assert "without runs in now (withdrawn or not yet redone" in page
    assert "DQN-LQR-LD on the pendulum swing-up (rise time)." in page
    assert "no longer a disagreement with the runs in now" not in page


def test_seed_spread_flags_a_cell_whose_seeds_scatter_more_than_the_papers(spec) -> None:
    eps = episodes()
    dqn = eps["variant"] == "DQN"
    eps.loc[dqn, "return"] += 100.0 * eps.loc[dqn, "seed"]  # DQN's 3 seeds end about 100 apart
    rep = reproduction(eps, spec, published_at(TRUE), range(5), resamples=20)
    spread = seed_spread(rep).set_index(["variant", "env", "metric"])
    wide = spread.loc[("DQN", "pendulum", "end")]
    # the seeds' own offsets are 0.05 apart against DQN's 100: SD 99.95; the paper's: 3.5 x sqrt(20) / t_19
    assert wide["sd"] == pytest.approx(99.95) and wide["sd_paper"] == pytest.approx(
        3.5 * 20**0.5 / 2.093, 1e-3
    )
    assert wide["wider"] and wide["p"] < 1e-6
    tight = spread.drop(("DQN", "pendulum", "end")).xs("end", level="metric")
    assert len(tight) >= 3 and not tight["wider"].any(), "seeds 0.05 apart are never wider than the paper's"
    section = render_page(rep, source="`test/`").split("## Seed spread")[1].split("## ")[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| pendulum swing-up")]
    assert rows[0].startswith("| pendulum swing-up | DQN | end performance | 3 | 100 | 7.48 |")
    assert all(" | end performance | " in ln or " | rise time | " in ln for ln in rows)
    assert f"{int(spread['wider'].sum())} of the {len(spread)} cells" in section
    # DQN's seeds differ beyond their end tests' noise (a rising line: its 6 last tests' own spread);
    # the others' 0.05 apart do not
    effects = rep.seed_effects.set_index(["variant", "env"])
    assert effects.loc[("DQN", "pendulum"), "p"] < 1e-6
    others = effects.drop(("DQN", "pendulum"))
    assert len(others) >= 3 and (others["p"] > 0.99).all()
    assert f"Is it the seeds? In {len(others)} of the {len(effects)} end cells" in section
    assert rows[0].endswith(f"| {effects.loc[('DQN', 'pendulum'), 'p']:.2g} |")


def test_end_tests_pool_each_runs_last_tenth_and_show_a_tail_the_mean_hides(spec) -> None:
    eps = episodes()  # 60 tests a run: the last 6 make its end performance
    failed = (eps["variant"] == "DQN") & (eps["test_index"] == 57)
    eps.loc[failed, "return"] = -5000.0  # one failed greedy test in each DQN run's last tenth
    pub = published_at(TRUE)
    sel = (pub["variant"] == "DQN") & (pub["env"] == "pendulum") & (pub["metric"] == "end")
    pub.loc[sel, "mean"] = -900.0
    rep = reproduction(eps, spec, pub, range(5), resamples=20)
    row = end_tests(eps, pub).set_index(["variant", "env"]).loc[("DQN", "pendulum")]
    dqn = eps[eps["variant"] == "DQN"]
    tail = dqn[dqn["test_index"] >= 54]["return"].to_numpy()  # 3 runs x their last 6 tests
    assert (row["runs"], row["tests"]) == (3, 18)
    cell = rep.cells.set_index(["variant", "env", "metric"]).loc[("DQN", "pendulum", "end")]
    assert row["mean"] == pytest.approx(cell["mean"]) == pytest.approx(tail.mean())
    assert row["median"] == pytest.approx(float(np.median(tail))) and row["median"] > row["mean"] + 300
    assert (row["worst"], row["best"]) == (-5000.0, tail.max())
    assert row["share_at_paper"] == pytest.approx(np.mean(tail >= -900.0)) and 0 < row["share_at_paper"] < 1
    assert list(end_tests(eps.iloc[:0], pub).columns) == list(rep.end.columns)  # no runs: an empty frame
    section = render_page(rep, source="`test/`").split("## End tests")[1].split("## ")[0]
    line = next(ln for ln in section.splitlines() if ln.startswith("| pendulum swing-up | DQN |"))
    head = f"| pendulum swing-up | DQN | 3 | 18 | {tail.mean():.4g} | {np.median(tail):.4g} |"
    assert line.startswith(head)
    lag1 = np.mean([lag1_autocorrelation(r.sort_values("test_index")["return"].to_numpy()[30:])
                    for _, r in dqn.groupby("run_id")])  # fmt: skip
    assert (
        row["late_lag1"] == pytest.approx(lag1) and row["late_lag1"] < 0.9
    )  # a lone failure breaks the line
    line_cell = end_tests(eps, pub).set_index(["variant", "env"]).loc[("DQN-LQR", "pendulum")]
    assert line_cell["late_lag1"] == pytest.approx(1.0)  # a rising line: each test follows the last
    assert "-5000 to" in line and line.endswith(
        f"| -900 | {100 * np.mean(tail >= -900.0):.0f} % | {lag1:.2f} |"
    )


GOOD = (
    'variant = "DQN"\nenv = "cartpole"\nmetric = "rise"\nstatus = "open"\nsuspect = "s"\nevidence = "#e"\n'
    'question = "q"\n'
)


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        (GOOD.replace('"open"', '"maybe"'), "status 'maybe'; valid: explained, open"),
        (GOOD.replace('"rise"', '"speed"'), "metric 'speed'; valid: rise, end"),
        (GOOD + 'colour = "red"\n', "unknown field 'colour'"),
        (GOOD.replace('suspect = "s"\n', ""), "missing 'suspect'"),
    ],
)
def test_a_bad_entry_is_refused_naming_it(entry: str, message: str) -> None:
    with pytest.raises(AnalysisError, match="cell 1") as e:
        parse_explanations("[[cell]]\n" + entry, "d.toml")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_two_entries_for_one_cell_and_a_stray_table_are_refused() -> None:
    with pytest.raises(AnalysisError, match="cell 2: a second entry for DQN cartpole rise"):
        parse_explanations(f"[[cell]]\n{GOOD}[[cell]]\n{GOOD}")
    with pytest.raises(AnalysisError, match="unknown table 'cells'"):
        parse_explanations(f"[[cells]]\n{GOOD}")


def test_the_projects_disagreements_file_parses_and_names_cells_of_table_1(spec) -> None:
    notes = parse_explanations((ROOT / "docs" / "disagreements.toml").read_text())
    assert notes
    for n in notes:
        assert n.variant in spec.variants and n.env in spec.envs, n


def test_every_link_of_the_committed_page_resolves() -> None:
    # the hand-written evidence fields and the generated record links: a fragment names a heading of the
    # page (by its rendered anchor), a path a file beside it
    page = (ROOT / "docs" / "reproduction.md").read_text()
    anchors = {_anchor(h) for h in re.findall(r"^#+ (.*)$", page, flags=re.M)}
    fragments = set(re.findall(r"\]\(#([^)]+)\)", page))
    assert "the-campaigns-grids" in fragments and fragments - anchors == set()
    links = {tuple(link.partition("#")[::2]) for link in re.findall(r"\]\(([^)#][^)]*)\)", page)}
    assert links and {p for p, _ in links if not (ROOT / "docs" / p).is_file()} == set()
    for path, fragment in (link for link in links if link[1]):
        text = (ROOT / "docs" / path).read_text()
        assert fragment in {_anchor(h) for h in re.findall(r"^#+ (.*)$", text, flags=re.M)}, (path, fragment)
    assert ("fidelity.md", "open-questions-noticed-measured-not-yet-settled") in links


def test_every_open_entry_names_a_row_of_the_open_questions() -> None:
    # issue 21, item 5: an open disagreement is a row in docs/fidelity.md's open questions
    questions = open_questions((ROOT / "docs" / "fidelity.md").read_text())
    assert len(questions) >= 5 and "DDPG's slower rise on the pendulum" in questions
    notes = parse_explanations((ROOT / "docs" / "disagreements.toml").read_text())
    opened = [n for n in notes if n.status == "open"]
    assert opened and {n.question for n in opened} - set(questions) == set()
    with pytest.raises(AnalysisError, match="cell 1: an open entry needs 'question'"):
        parse_explanations("[[cell]]\n" + GOOD.replace('question = "q"\n', ""))
