"""``lqrrepro variants``: the twelve variants of the paper and what each combines."""

from __future__ import annotations

import json

import typer

from lqrrepro.learn.variants import VARIANTS, Variant


def variants(as_json: bool = typer.Option(False, "--json", help="print one JSON object per variant")) -> None:
    """List the variants: algorithm, LQR embedding (none, capture, abstract, integrated) and dynamics.

    Every listed variant runs. --json prints one object per line, in Table 1's order, with the keys name,
    algorithm (dqn|ddpg), embedding (none|capture|abstract|integrated), dynamics (known|learned: how
    the LQR gets its model; null without an LQR) and description.

    Example:

    \b
    lqrrepro variants
    lqrrepro variants --json
    """
    if as_json:
        for v in VARIANTS.values():
            typer.echo(json.dumps({"name": v.name, "algorithm": v.algorithm, "embedding": v.embedding,
                                   "dynamics": _dynamics(v), "description": v.describe()}))  # fmt: skip
        return
    width = max(len(name) for name in VARIANTS)
    typer.echo(f"{'variant':<{width}}  {'algorithm':<9}  {'embedding':<10}  {'dynamics':<8}  combines")
    for v in VARIANTS.values():
        dynamics = _dynamics(v) or "-"
        typer.echo(f"{v.name:<{width}}  {v.algorithm:<9}  {v.embedding:<10}  {dynamics:<8}  {v.describe()}")
    typer.echo("not defined: DDPG-LQR-A (the abstract LQR option needs a discrete action set: DQN only)")


def _dynamics(v: Variant) -> str | None:
    """Where the variant's LQR gets its model: ``known``, ``learned``, or None (no LQR)."""
    if v.embedding == "none":
        return None
    return "learned" if v.learned_dynamics else "known"
