"""Run-filter options shared by ``status``, ``retry`` and ``cancel``."""

from __future__ import annotations

from typing import Annotated

import typer

RecipeFilter = Annotated[str | None, typer.Option("--recipe", help="only runs of the recipe with this name")]
VariantFilter = Annotated[list[str], typer.Option("--variant", help="only this variant (repeatable)")]
EnvFilter = Annotated[list[str], typer.Option("--env", help="only this task (repeatable)")]
SeedsFilter = Annotated[str | None, typer.Option("--seeds", help="seeds, e.g. 0-19 or 0,3,5-7")]
