"""Options shared by commands, each declared once: the recipe a command loads and its ``--set``
overrides, the selection of variants, tasks and seeds, run filters (``status``, ``retry``, ``cancel``),
rise-rule overrides, ``--from-export``; and the one-line check of a choice among named values.

A command gives the default beside the alias (``recipe: RecipeOption = "paper"``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from lqrrepro.errors import LqrreproError

SEEDS_HELP = "seeds, e.g. 0-19 or 0,3,5-7"

RecipeOption = Annotated[str, typer.Option("--recipe", help="recipe name (in recipes/) or .toml path")]
"the recipe a command loads (queue, run, rollout, table, compare, sensitivity, figures)"
SetOption = Annotated[list[str], typer.Option("--set", help="recipe override path.to.key=value (repeatable)")]
SeedsOption = Annotated[str, typer.Option("--seeds", help=SEEDS_HELP)]
"the seeds of a command that always has some (run: 0-9)"

RecipeFilter = Annotated[str | None, typer.Option("--recipe", help="only runs of the recipe with this name")]
"the runs a command acts on, by the name their recipe had when queued (status, retry, cancel)"
VariantFilter = Annotated[list[str], typer.Option("--variant", help="only this variant (repeatable)")]
EnvFilter = Annotated[list[str], typer.Option("--env", help="only this task (repeatable)")]
SeedsFilter = Annotated[str | None, typer.Option("--seeds", help=SEEDS_HELP)]

# Analysis-only overrides of the recipe's rise rule, shared by table, compare and sensitivity: no rerun.
RiseAtOption = Annotated[
    str | None,
    typer.Option(
        "--rise-at", help="date the rise at the first or last (third) of the 3 tests; default: recipe's"
    ),
]
ThresholdOption = Annotated[
    list[str],
    typer.Option(
        "--threshold", help="rise threshold ENV=VALUE, e.g. flyer=-7 (repeatable); default: recipe's"
    ),
]

FromExportOption = Annotated[
    list[Path] | None,
    typer.Option(
        "--from-export",
        help="read the runs from a directory that `lqrrepro export` wrote instead of --db (repeatable: "
        "several exports read as one, e.g. a campaign's and a grid study's)",
    ),
]
"shared by table, compare, figures and sensitivity: the same numbers as the database it was exported from"


def check_choice(name: str, value: str, valid: tuple[str, ...]) -> None:
    """Refuse ``value`` unless it is one of ``valid`` (a one-line error naming both)."""
    if value not in valid:
        raise LqrreproError(f"unknown {name} {value!r}; valid: {', '.join(valid)}")
