"""``lqrrepro variants``: the twelve variants of the paper and what each combines."""

from __future__ import annotations

import json

import typer

from lqrrepro.learn.variants import VARIANTS


def variants(as_json: bool = typer.Option(False, "--json", help="print one JSON object per variant")) -> None:
    """List the variants: algorithm, LQR embedding (none, capture, abstract, integrated) and dynamics.

    Example:

    \b
    lqrrepro variants
    lqrrepro variants --json
    """
    if as_json:
        for v in VARIANTS.values():
            typer.echo(json.dumps({"name": v.name, "algorithm": v.algorithm, "embedding": v.embedding,
                                   "dynamics": "learned" if v.learned_dynamics else "known",
                                   "description": v.describe()}))  # fmt: skip
        return
    width = max(len(name) for name in VARIANTS)
    typer.echo(f"{'variant':<{width}}  {'algorithm':<9}  {'embedding':<10}  {'dynamics':<8}  combines")
    for v in VARIANTS.values():
        dynamics = "-" if v.embedding == "none" else ("learned" if v.learned_dynamics else "known")
        typer.echo(f"{v.name:<{width}}  {v.algorithm:<9}  {v.embedding:<10}  {dynamics:<8}  {v.describe()}")
    typer.echo("not defined: DDPG-LQR-A (the abstract LQR option needs a discrete action set: DQN only)")
