"""``lqrrepro rollout``: one test episode of a fixed controller (zero action or known-model LQR)."""

from __future__ import annotations

import json

import typer

from lqrrepro.commands._options import RecipeOption, SetOption
from lqrrepro.recipe import TASK_HELP, load_recipe


def rollout(
    env: str = typer.Argument(..., help=TASK_HELP),
    controller: str = typer.Option(
        "lqr", "--controller", help="controller: zero or lqr (the known-model LQR)"
    ),
    overrides: SetOption = [],  # noqa: B006 - never mutated
    recipe: RecipeOption = "paper",
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Run one test episode from the task's test start with a fixed controller; print return and steps.

    The LQR is the known-model one at the goal (central-difference A, B of one control step, DARE,
    feedforward), its action clipped to the action range.

    Example:

    \b
    lqrrepro rollout pendulum --controller zero
    lqrrepro rollout flyer --controller lqr --set flyer.obstacle=false --json
    """
    from lqrrepro.control.rollout import run_test_episode  # raises for an unknown task or controller

    result = run_test_episode(load_recipe(recipe, overrides), env, controller)
    if as_json:
        out: dict[str, object] = {
            "env": result.env,
            "controller": result.controller,
            "return": result.return_,
            "steps": result.steps,
        }
        if result.lqr is not None:
            out["A"] = result.lqr.A.tolist()
            out["B"] = result.lqr.B.tolist()
            out["gain"] = result.lqr.K.tolist()
            out["feedforward"] = result.lqr.u_ff.tolist()
        typer.echo(json.dumps(out))
        return
    typer.echo(f"{result.env} {result.controller}: return {result.return_:.10g} in {result.steps} steps")
    if result.lqr is not None:
        typer.echo(f"gain K = {result.lqr.K.tolist()}  (DARE: {result.lqr.method})")
        typer.echo(f"feedforward u_ff = {result.lqr.u_ff.tolist()}")
