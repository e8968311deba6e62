"""Ours vs published: cell consistency, Kendall's tau, and the paper's claims decided on both tables."""

from __future__ import annotations

import io
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from analysis_helpers import PUBLISHED_CSV, compile_latex, fill_store, write_recipe
from scipy import stats as sps
from typer.testing import CliRunner

from lqrrepro.analysis.compare import (
    BOUND_UNDECIDED,
    CLAIMS,
    FAILS,
    HOLDS,
    INCONSISTENT,
    RUNS_SHORTER,
    SLOWER_BOUND,
    UNDECIDED,
    Best,
    BestOrEquivalent,
    Better,
    Claim,
    Equivalent,
    TestResult,
    combine,
    compare,
    compare_cells,
    evaluate_claim,
    rank_agreement,
    render_latex,
    render_markdown,
)
from lqrrepro.analysis.stats import (
    AnalysisError,
    cell_summaries,
    censored_rise_test,
    published_cells,
    welch_p,
)
from lqrrepro.analysis.table import format_mean_ci, run_length_s
from lqrrepro.cli import app
from lqrrepro.recipe import load_recipe

# shared/ lies beside the checkout, on developer machines and in CI alike.
PAPER_TEX = Path(__file__).resolve().parents[2] / "shared" / "reference" / "caarls2020-paper.tex"


@pytest.fixture(scope="module")
def paper() -> pd.DataFrame:
    return published_cells(pd.read_csv(PUBLISHED_CSV))


def _cells(rows: list[tuple[str, str, str, float, float, int]]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["variant", "env", "metric", "mean", "ci", "n"])


def test_the_published_table_against_itself(paper: pd.DataFrame) -> None:
    c = compare_cells(paper, paper)
    assert len(c) == 72 and c["consistent"].all() and (c["diff"] == 0).all()
    ranks = rank_agreement(paper, paper)
    assert len(ranks) == 2 * 3 * 2 and ranks["tau"].to_numpy() == pytest.approx(1.0)
    assert ranks.set_index(["family", "env", "metric"])["n"].to_dict()[("DQN", "flyer", "rise")] == 7


def test_cell_consistency_uses_the_combined_half_width() -> None:
    paper = _cells(
        [("DQN", "pendulum", "end", -802.0, 3.0, 20), ("DQN-LQR", "pendulum", "end", -736.0, 9.0, 20)]
    )
    ours = _cells(
        [("DQN", "pendulum", "end", -797.0, 4.0, 5), ("DQN-LQR", "pendulum", "end", -720.0, 12.0, 5)]
    )
    c = compare_cells(ours, paper).set_index("variant")
    # |5| <= sqrt(3^2 + 4^2) = 5 (edge counts as consistent); |16| > sqrt(9^2 + 12^2) = 15
    assert c.loc["DQN", "bound"] == pytest.approx(5.0) and bool(c.loc["DQN", "consistent"])
    assert c.loc["DQN-LQR", "bound"] == pytest.approx(15.0) and not bool(c.loc["DQN-LQR", "consistent"])


def test_kendall_tau_against_scipy(paper: pd.DataFrame) -> None:
    ours = paper.copy()
    ddpg_rise = (
        (ours["variant"].str.startswith("DDPG")) & (ours["env"] == "pendulum") & (ours["metric"] == "rise")
    )
    ours.loc[ddpg_rise, "mean"] = 1000.0 - ours.loc[ddpg_rise, "mean"]  # every rank reversed, ties kept
    r = rank_agreement(ours, paper).set_index(["family", "env", "metric"])
    expected = sps.kendalltau(ours.loc[ddpg_rise, "mean"], paper.loc[ddpg_rise, "mean"]).statistic
    assert r.loc[("DDPG", "pendulum", "rise"), "tau"] == pytest.approx(expected)
    assert r.loc[("DDPG", "pendulum", "rise"), "tau"] == pytest.approx(-1.0)
    assert r.loc[("DQN", "pendulum", "rise"), "tau"] == pytest.approx(1.0)


def test_claim_verdicts_on_the_published_table(paper: pd.DataFrame) -> None:
    verdicts = {c.key: evaluate_claim(c, paper) for c in CLAIMS}
    # (a) no LQR variant is significantly worse than DQN, but on the flyer DQN-LQR (-6.9 +- 2.0) and
    #     DQN-LQR-A-LD (-5.4 +- 1.8) are not significantly better than DQN (-5.4 +- 0.8)
    assert verdicts["a"].verdict == UNDECIDED
    # (b) DQN-LQR-IA is the best DQN end performance on the pendulum and cart-pole, -4.3 ties on the flyer
    assert verdicts["b"].verdict == HOLDS
    # (c) flyer end: DQN-LQR-LD -4.5 +- 1.2 vs DQN-LQR -6.9 +- 2.0 differ (Welch p ~ 0.04)
    assert verdicts["c"].verdict == FAILS
    failing = [r.detail for r in verdicts["c"].results if r.verdict == FAILS]
    assert any("flyer end: DQN-LQR-LD" in d and "vs DQN-LQR " in d for d in failing)
    # (d) flyer: DDPG-LQR-IA 5470 +- 841 is not significantly faster than DDPG-LQR-IA-LD 6140 +- 912
    assert verdicts["d"].verdict == UNDECIDED
    # (e) cart-pole rise: DDPG-LQR 1025 +- 351 vs DDPG 1590 +- 600 is not significant (p ~ 0.10)
    assert verdicts["e"].verdict == UNDECIDED


def test_one_welch_decision_by_hand() -> None:
    # flyer end, DQN-LQR-LD (-4.5 +- 1.2) vs DQN-LQR (-6.9 +- 2.0), n = 20 each
    t = sps.t.ppf(0.975, 19)
    s1, s2 = 1.2 * math.sqrt(20) / t, 2.0 * math.sqrt(20) / t
    p = sps.ttest_ind_from_stats(-4.5, s1, 20, -6.9, s2, 20, equal_var=False).pvalue
    assert 0.03 < p < 0.05
    cells = _cells(
        [("DQN-LQR-LD", "flyer", "end", -4.5, 1.2, 20), ("DQN-LQR", "flyer", "end", -6.9, 2.0, 20)]
    )
    claim = Claim("x", "", "", (Equivalent("DQN-LQR-LD", "DQN-LQR", "flyer", "end"),))
    result = evaluate_claim(claim, cells)
    assert result.verdict == FAILS and f"p={p:.2g}" in result.results[0].detail


def test_each_test_kind_three_ways() -> None:
    def cell(v: str, mean: float, ci: float, metric: str = "end") -> tuple[str, str, str, float, float, int]:
        return (v, "pendulum", metric, mean, ci, 20)

    def verdict(test: object, rows: list) -> str:
        return evaluate_claim(Claim("x", "", "", (test,)), _cells(rows)).verdict  # type: ignore[arg-type]

    better = Better("DQN-LQR", "DQN", "pendulum", "end")
    assert verdict(better, [cell("DQN-LQR", -700, 5), cell("DQN", -800, 5)]) == HOLDS
    assert verdict(better, [cell("DQN-LQR", -800, 5), cell("DQN", -700, 5)]) == FAILS
    assert verdict(better, [cell("DQN-LQR", -701, 5), cell("DQN", -700, 5)]) == UNDECIDED
    rise = Better("DQN-LQR", "DQN", "pendulum", "rise")  # lower is better for rise time
    assert verdict(rise, [cell("DQN-LQR", 100, 5, "rise"), cell("DQN", 200, 5, "rise")]) == HOLDS
    equiv = Equivalent("DQN-LQR-LD", "DQN-LQR", "pendulum", "end")
    assert verdict(equiv, [cell("DQN-LQR-LD", -700, 5), cell("DQN-LQR", -703, 4)]) == HOLDS
    assert verdict(equiv, [cell("DQN-LQR-LD", -700, 5), cell("DQN-LQR", -720, 4)]) == FAILS
    assert verdict(equiv, [cell("DQN-LQR-LD", -700, 5), cell("DQN-LQR", -706, 4)]) == UNDECIDED
    boe = BestOrEquivalent("DQN-LQR-IA", "pendulum", "end")
    assert verdict(boe, [cell("DQN-LQR-IA", -713, 2), cell("DQN", -802, 3)]) == HOLDS
    assert verdict(boe, [cell("DQN-LQR-IA", -716, 2), cell("DQN-LQR-A", -714, 3)]) == HOLDS  # inside CI
    assert verdict(boe, [cell("DQN-LQR-IA", -730, 2), cell("DQN-LQR-A", -714, 3)]) == FAILS
    assert verdict(boe, [cell("DQN-LQR-IA", -718, 4), cell("DQN-LQR-A", -714, 3)]) == UNDECIDED
    best = Best("DDPG-LQR-IA", "pendulum", "end")
    assert (
        verdict(best, [cell("DDPG-LQR-IA", -3, 1), cell("DDPG", -10, 1), cell("DDPG-LQR", -12, 1)]) == HOLDS
    )
    assert (
        verdict(best, [cell("DDPG-LQR-IA", -3, 1), cell("DDPG", -3.5, 1), cell("DDPG-LQR", -12, 1)])
        == UNDECIDED
    )
    assert verdict(best, [cell("DDPG-LQR-IA", -10, 1), cell("DDPG", -3, 1)]) == FAILS
    assert verdict(best, [cell("DDPG", -3, 1)]) == UNDECIDED  # no data for the variant


def test_combine() -> None:
    assert combine([HOLDS, HOLDS]) == HOLDS
    assert combine([HOLDS, UNDECIDED]) == UNDECIDED
    assert combine([UNDECIDED, FAILS, HOLDS]) == FAILS
    assert combine([]) == UNDECIDED


def test_claims_cover_the_brief_and_quote_the_paper() -> None:
    assert [c.key for c in CLAIMS] == ["a", "b", "c", "d", "e"]
    assert len(CLAIMS[0].tests) == 18 and len(CLAIMS[2].tests) == 30
    if not PAPER_TEX.exists():
        pytest.skip("the paper's source is not on this machine")
    text = re.sub(r"\s+", " ", PAPER_TEX.read_text()).replace(
        "Figure~\\ref{fig:results:evolution_dqn}", "Figure 1"
    )
    for c in CLAIMS:
        assert c.sentence in text, c.key


def test_renderings(paper: pd.DataFrame, tmp_path: Path) -> None:
    result = compare(paper, paper)
    md = render_markdown(result)
    assert "72 of 72 cells consistent" in md and md.count("| (") == 5
    # the published cells in the paper's own digits; ours padded to the half-width's decimals
    assert "| -802.0 ± 3.5 (n=20) | -802 ± 3.5 |" in md and "| -214 ± 2.4 |" in md
    tex = render_latex(result)
    assert "\\label{tab:compare-claims}" in tex
    compile_latex(tex, tmp_path)


def test_compare_command_on_a_store(tmp_path: Path) -> None:
    from test_table import SEEDS, VARIANTS, synthetic_returns

    recipe = write_recipe(tmp_path, "synthetic", VARIANTS, SEEDS)
    url = f"sqlite:///{tmp_path / 'c.db'}"
    fill_store(url, load_recipe(recipe), synthetic_returns)
    res = CliRunner().invoke(app, ["--db", url, "compare", "--recipe", str(recipe)])
    assert res.exit_code == 0, res.output
    assert "cells consistent with the paper" in res.stdout and "| DQN-LQR-IA |" in res.stdout
    # claims whose variants are missing in this sweep are undecided for lack of data
    assert "**undecided** (no data for" in res.stdout
    res = CliRunner().invoke(app, ["--db", url, "compare", "--recipe", str(recipe), "--format", "latex"])
    assert res.exit_code == 0, res.output
    compile_latex(res.stdout, tmp_path)


# --------------------------------------------------------------------------------------------
# Censored cells: runs that never rose make a rise cell a lower bound.
# --------------------------------------------------------------------------------------------


def _runs(variant: str, env: str, rises: list[float | None], run_length: float) -> list[dict[str, object]]:
    """One run per entry of ``rises`` in the columns of ``stats.run_summaries`` (None: never rose)."""
    return [
        {"variant": variant, "env": env, "seed": seed, "rise": run_length if r is None else r,
         "censored": r is None, "end": -800.0 + seed}
        for seed, r in enumerate(rises)
    ]  # fmt: skip


def _cells_of(runs: pd.DataFrame, run_length: float) -> pd.DataFrame:
    """The cells of ``runs`` as ``stats.cell_summaries`` gives them, with ``build_table``'s run length."""
    return cell_summaries(runs).assign(run_length=run_length)


def _one_rise_cell(rises: list[float | None], run_length: float, variant: str = "DQN") -> pd.DataFrame:
    env = "pendulum"
    cells = _cells_of(pd.DataFrame(_runs(variant, env, rises, run_length)), run_length)
    return cells[cells["metric"] == "rise"]


def _paper_rise(mean: float, ci: float, variant: str = "DQN") -> pd.DataFrame:
    return _cells([(variant, "pendulum", "rise", mean, ci, 20)])


def test_a_censored_cell_whose_bound_lies_above_the_paper_is_slower_not_no() -> None:
    # the demo's pendulum DDPG: 3 runs that never rose within 450 s against the paper's 213 +- 67
    cell = compare_cells(_one_rise_cell([None, None, None], 450.0), _paper_rise(213.0, 67.0)).iloc[0]
    assert cell["verdict"] == SLOWER_BOUND and pd.isna(cell["consistent"])
    assert cell["n_censored"] == 3 and "3 of 3 runs never rose within 450 s" in cell["verdict_reason"]
    # one risen run among censored ones: still a bound, above the paper by more than the combined width
    partly = _one_rise_cell([900.0, None, None, None], 1000.0)
    c = compare_cells(partly, _paper_rise(213.0, 67.0)).iloc[0]
    assert c["diff"] > c["bound"] and c["verdict"] == SLOWER_BOUND
    # the same numbers as measured values would be "no"
    measured = partly.assign(n_censored=0)
    assert compare_cells(measured, _paper_rise(213.0, 67.0)).iloc[0]["verdict"] == INCONSISTENT


def test_a_censored_cell_of_runs_shorter_than_the_published_rise_is_not_comparable() -> None:
    # the demo's flyer: runs of 200 s, none rose, against a published rise of 7749 +- 561 s
    cell = compare_cells(_one_rise_cell([None, None, None], 200.0), _paper_rise(7749.0, 561.0)).iloc[0]
    assert cell["verdict"] == RUNS_SHORTER and pd.isna(cell["consistent"])
    assert "less than the published rise of 7749 s" in cell["verdict_reason"]
    # measured, the same cell would be called inconsistent (the "no")
    measured = _one_rise_cell([None, None, None], 200.0).assign(n_censored=0)
    assert compare_cells(measured, _paper_rise(7749.0, 561.0)).iloc[0]["verdict"] == INCONSISTENT


def test_a_censored_cell_neither_above_nor_cut_short_is_undecided_with_the_reason() -> None:
    # long runs, one of five never rose: the bound 370 is inside the paper's reach, the true mean unknown
    cells = _one_rise_cell([250.0, 300.0, 350.0, 450.0, None], 500.0)
    cell = compare_cells(cells, _paper_rise(350.0, 46.0)).iloc[0]
    assert cell["diff"] <= cell["bound"] and cell["run_length"] >= 350.0
    assert cell["verdict"] == BOUND_UNDECIDED and pd.isna(cell["consistent"])
    assert "1 of 5 runs never rose within 500 s" in cell["verdict_reason"]
    assert (
        f"within {format_mean_ci(cell['diff'], cell['bound'])[1]} of the paper's 350"
        in cell["verdict_reason"]
    )
    # far below the paper, with long runs: still undecided (the censored run could be very late)
    below = compare_cells(_one_rise_cell([50.0, 60.0, 70.0, 80.0, None], 2100.0), _paper_rise(2000.0, 50.0))
    assert (
        below.iloc[0]["verdict"] == BOUND_UNDECIDED
        and "below the paper's 2000" in below.iloc[0]["verdict_reason"]
    )


def test_a_censored_cell_without_a_run_length_is_refused() -> None:
    cells = _one_rise_cell([None, 100.0, 200.0], 450.0).drop(columns="run_length")
    with pytest.raises(AnalysisError, match="DQN on pendulum .rise. has censored runs but no run_length"):
        compare_cells(cells, _paper_rise(213.0, 67.0))


def test_rank_agreement_leaves_censored_cells_out_and_counts_them(paper: pd.DataFrame) -> None:
    ours = paper.copy()
    ours["n_censored"], ours["run_length"] = 0, 900.0
    here = (ours["variant"].str.startswith("DQN")) & (ours["env"] == "pendulum") & (ours["metric"] == "rise")
    # the fastest published DQN variant becomes our slowest, censored: ranked as a value it would reverse
    fastest = ours[here]["mean"].idxmin()
    ours.loc[fastest, ["mean", "n_censored"]] = [900.0, 2]
    r = rank_agreement(ours, paper).set_index(["family", "env", "metric"]).loc[("DQN", "pendulum", "rise")]
    kept = here & (ours.index != fastest)
    expected = sps.kendalltau(ours.loc[kept, "mean"], paper.loc[kept, "mean"]).statistic
    as_value = sps.kendalltau(ours.loc[here, "mean"], paper.loc[here, "mean"]).statistic
    assert r["n"] == int(here.sum()) - 1 and r["n_left_out"] == 1
    assert r["tau"] == pytest.approx(expected) and r["tau"] != pytest.approx(as_value)
    # every cell but one censored: nothing to rank, the row says how many were left out
    ours.loc[here & (ours.index != fastest), "n_censored"] = 1
    ours.loc[fastest, "n_censored"] = 0
    r = rank_agreement(ours, paper).set_index(["family", "env", "metric"]).loc[("DQN", "pendulum", "rise")]
    assert r["n"] == 1 and r["n_left_out"] == int(here.sum()) - 1 and math.isnan(r["tau"])
    md = render_markdown(compare(ours, paper))
    assert "cells with runs that never rose are left out" in md
    assert f"| DQN | pendulum swing-up | rise time | 1 | {int(here.sum()) - 1} | - | - |" in md


def _verdict(
    test: object, runs: list[dict[str, object]], run_length: float, with_runs: bool = True
) -> TestResult:
    """One test decided on the cells of ``runs`` (with the runs at hand, unless ``with_runs`` is False)."""
    frame = pd.DataFrame(runs)
    claim = Claim("x", "", "", (test,))  # type: ignore[arg-type]
    return evaluate_claim(claim, _cells_of(frame, run_length), frame if with_runs else None).results[0]


def test_better_on_censored_rise_cells_uses_gehans_test_on_the_runs() -> None:
    fast = _runs("DDPG-LQR", "cartpole", [300.0, 350.0, 420.0, 500.0, 380.0], 3500.0)
    slow = _runs("DDPG", "cartpole", [1800.0, None, 2500.0, None, None], 3500.0)
    test = Better("DDPG-LQR", "DDPG", "cartpole", "rise")
    expected = censored_rise_test(
        np.array([300.0, 350.0, 420.0, 500.0, 380.0]), np.zeros(5, bool),
        np.array([1800.0, 3500.0, 2500.0, 3500.0, 3500.0]), np.array([0, 1, 0, 1, 1], bool), 3500.0,
    ).p  # fmt: skip
    result = _verdict(test, fast + slow, 3500.0)
    assert expected < 0.05 and result.verdict == HOLDS
    assert f"Gehan p={expected:.2g}, censored at 3500 s" in result.detail and "DDPG 2960±" in result.detail
    assert "†3" in result.detail
    # the other way round it does not hold
    assert _verdict(Better("DDPG", "DDPG-LQR", "cartpole", "rise"), fast + slow, 3500.0).verdict == FAILS
    # without the runs there is no valid test: undecided, and the reason says why
    result = _verdict(test, fast + slow, 3500.0, with_runs=False)
    assert result.verdict == UNDECIDED and "the runs are needed" in result.detail


def test_a_bound_is_not_a_mean_for_welch() -> None:
    # the demo's pendulum: DDPG never rose in 450 s, DDPG-LQR-IA rose at 135-225 s, 3 seeds each. Welch on
    # the bound 450 +- 0 calls that significant; Gehan's exact test cannot reach p < 0.05 with 3 + 3 runs
    runs = _runs("DDPG-LQR-IA", "pendulum", [135.0, 180.0, 225.0], 450.0)
    runs += _runs("DDPG", "pendulum", [None, None, None], 450.0)
    cells = _cells_of(pd.DataFrame(runs), 450.0).set_index(["variant", "metric"])
    a, b = cells.loc[("DDPG-LQR-IA", "rise")], cells.loc[("DDPG", "rise")]
    assert welch_p(a["mean"], a["ci"], 3, b["mean"], b["ci"], 3) < 0.05
    result = _verdict(Better("DDPG-LQR-IA", "DDPG", "pendulum", "rise"), runs, 450.0)
    assert result.verdict == UNDECIDED and "Gehan p=0.1," in result.detail


def test_equivalence_is_never_shown_by_bounds() -> None:
    # every run of both never rose: the bounds are identical, the rise times unknown
    runs = _runs("DQN-LQR-LD", "flyer", [None] * 4, 200.0) + _runs("DQN-LQR", "flyer", [None] * 4, 200.0)
    result = _verdict(Equivalent("DQN-LQR-LD", "DQN-LQR", "flyer", "rise"), runs, 200.0)
    assert result.verdict == UNDECIDED and "Gehan p=1" in result.detail and "bound" in result.detail
    # measured, the same numbers hold as equivalent
    measured = [dict(r, censored=False) for r in runs]
    assert _verdict(Equivalent("DQN-LQR-LD", "DQN-LQR", "flyer", "rise"), measured, 200.0).verdict == HOLDS
    # a significant Gehan difference still refutes it
    runs = _runs("DQN-LQR-LD", "flyer", [20.0, 30.0, 25.0, 40.0, 35.0], 200.0)
    runs += _runs("DQN-LQR", "flyer", [None] * 5, 200.0)
    assert _verdict(Equivalent("DQN-LQR-LD", "DQN-LQR", "flyer", "rise"), runs, 200.0).verdict == FAILS


def test_best_and_best_or_equivalent_with_censored_rows() -> None:
    ia = _runs("DDPG-LQR-IA", "flyer", [40.0, 60.0, 50.0, 45.0, 55.0], 200.0)
    plain = _runs("DDPG", "flyer", [None] * 5, 200.0)
    capture = _runs("DDPG-LQR", "flyer", [150.0, None, None, 190.0, None], 200.0)
    assert _verdict(Best("DDPG-LQR-IA", "flyer", "rise"), ia + plain + capture, 200.0).verdict == HOLDS
    # three seeds a side: no exact test reaches 0.05, so undecided (the demo's claim (d))
    few = _runs("DDPG-LQR-IA", "flyer", [40.0, 60.0, 50.0], 200.0) + _runs("DDPG", "flyer", [None] * 3, 200.0)
    result = _verdict(Best("DDPG-LQR-IA", "flyer", "rise"), few, 200.0)
    assert result.verdict == UNDECIDED and "Gehan p=0.1" in result.detail
    # a measured row with the best mean is the best: the censored rows are slower than their bounds
    boe = BestOrEquivalent("DDPG-LQR-IA", "flyer", "rise")
    assert _verdict(boe, ia + plain + capture, 200.0).verdict == HOLDS
    # a censored row cannot be shown best or equivalent, but a significantly faster row refutes it
    result = _verdict(BestOrEquivalent("DDPG-LQR", "flyer", "rise"), ia + plain + capture, 200.0)
    assert result.verdict == FAILS and "vs DDPG-LQR-IA" in result.detail
    result = _verdict(BestOrEquivalent("DDPG-LQR", "flyer", "rise"), plain + capture, 200.0)
    assert result.verdict == UNDECIDED and "is the best mean; †" in result.detail


# The demo recipe's shape (pendulum 450 s, flyer 200 s, 3 seeds) with synthetic runs that censor as the
# demo's did: nothing rises on the flyer, DDPG never on the pendulum, one DQN seed never.
DEMO_RUN_LENGTH = {"pendulum": 450.0, "flyer": 200.0}
DEMO_THRESHOLD = {"pendulum": -1000.0, "flyer": -10.0}


def demo_returns(variant: str, env: str, seed: int) -> list[tuple[float, float]]:
    thr, length = DEMO_THRESHOLD[env], DEMO_RUN_LENGTH[env]
    times = [length * i / 10 for i in range(11)]
    never = env == "flyer" or variant == "DDPG" or (variant, seed) == ("DQN", 2)
    if never:
        return [(t, thr - 5.0) for t in times]
    # above from test seed + 1 on: the rise is its third, at (seed + 3) / 10 of the run
    return [(t, thr + 5.0 * i if i > seed else thr - 5.0) for i, t in enumerate(times)]


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory: pytest.TempPathFactory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('demo') / 'demo.db'}"
    recipe = load_recipe("demo")
    assert {e: run_length_s(recipe, e) for e in DEMO_RUN_LENGTH} == DEMO_RUN_LENGTH
    fill_store(url, recipe, demo_returns)
    return url


def _compare(url: str, *args: str) -> str:
    res = CliRunner().invoke(app, ["--db", url, "compare", "--recipe", "demo", *args])
    assert res.exit_code == 0, res.output
    return res.stdout


def test_the_demos_censored_cells_in_every_output(demo_store: str, tmp_path: Path) -> None:
    md = _compare(demo_store)
    rows = {
        tuple(c.strip() for c in line.split("|")[1:4]): line
        for line in md.splitlines()
        if "| rise time |" in line and "(n=" in line  # the cell rows, not the ranks
    }
    flyer = rows[("2d flyer", "DQN", "rise time")]
    assert "| 200 ± 0 †3 (n=3) |" in flyer and f"| {RUNS_SHORTER} |" in flyer
    ddpg = rows[("pendulum swing-up", "DDPG", "rise time")]
    assert "| 450 ± 0 †3 (n=3) |" in ddpg and "| ≥ 237 |" in ddpg and f"| {SLOWER_BOUND} |" in ddpg
    dqn = rows[("pendulum swing-up", "DQN", "rise time")]
    assert " †1 (n=3) |" in dqn and f"| {BOUND_UNDECIDED}: 1 of 3 runs never rose within 450 s" in dqn
    # no censored cell is called "no" (or "yes") as if measured; the measured ones still are
    for key, line in rows.items():
        censored = "†" in line.split("|")[4]
        assert censored != (line.rstrip().endswith("| no |") or line.rstrip().endswith("| yes |")), key
    assert (
        "cells with runs that never rose (†k) compared as lower bounds: 1 slower than published, 5 not "
        "comparable (runs shorter than the published rise), 1 undecided" in md
    )
    # claim (d) on the flyer's rise: every run censored on both sides, decided by Gehan's test (p = 1)
    claim_d = next(line for line in md.splitlines() if line.startswith("| (d) |"))
    assert (
        "**undecided** (flyer rise: DDPG-LQR-IA 200±0†3 vs DDPG 200±0†3, Gehan p=1, censored at 200 s"
        in claim_d
    )

    table = pd.read_csv(io.StringIO(_compare(demo_store, "--format", "csv")))
    rise = table[table["metric"] == "rise"].set_index(["variant", "env"])
    assert rise.loc[("DDPG", "pendulum"), "n_censored"] == 3
    assert rise.loc[("DDPG", "pendulum"), "verdict"] == SLOWER_BOUND
    assert (rise.xs("flyer", level="env")["verdict"] == RUNS_SHORTER).all()
    assert rise.loc[("DQN", "pendulum"), "verdict"] == BOUND_UNDECIDED
    assert rise["consistent"].isna().sum() == (rise["n_censored"] > 0).sum()

    tex = _compare(demo_store, "--format", "latex")
    assert "450 $\\pm$ 0$^{\\dagger3}$" in tex and "\\textbf{slower} (bound)" in tex and "runs shorter" in tex
    assert "$^\\dagger$3" in tex  # claim (d)'s reason, escaped
    compile_latex(tex, tmp_path)


def test_an_unknown_compare_format_is_a_one_line_error(demo_store: str) -> None:
    res = CliRunner().invoke(app, ["--db", demo_store, "compare", "--recipe", "demo", "--format", "html"])
    assert res.exit_code == 2
    assert res.output.strip().splitlines()[-1].endswith("unknown format 'html'; valid: markdown, latex, csv")
