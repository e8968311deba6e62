"""Ours vs published: cell consistency, Kendall's tau, and the paper's claims decided on both tables."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pandas as pd
import pytest
from analysis_helpers import PUBLISHED_CSV, compile_latex, fill_store, write_recipe
from scipy import stats as sps
from typer.testing import CliRunner

from lqrrepro.analysis.compare import (
    CLAIMS,
    FAILS,
    HOLDS,
    UNDECIDED,
    Best,
    BestOrEquivalent,
    Better,
    Claim,
    Equivalent,
    combine,
    compare,
    compare_cells,
    evaluate_claim,
    rank_agreement,
    render_latex,
    render_markdown,
)
from lqrrepro.analysis.stats import published_cells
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
