"""Print the learned-gain table of an export's -LD runs (lqrrepro.analysis.learned_gains), for a page.

python bench/ld_gains_table.py results/ld-rules
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from lqrrepro.analysis.learned_gains import gain_summary, render_gains
from lqrrepro.control.lqr import known_model_lqr
from lqrrepro.envs import make_task
from lqrrepro.recipe import Recipe
from lqrrepro.store import export_files


def main() -> None:
    if len(sys.argv) != 2:
        raise SystemExit("usage: ld_gains_table.py EXPORT_DIR")
    export = Path(sys.argv[1])
    runs = pd.read_csv(export / "runs.csv", dtype={"grid_point": str})
    diagnostics = [json.loads(line) for line in export_files.read_lines(export, export_files.DIAGNOSTICS)]
    recipe = Recipe.from_dict(json.loads((export / "recipe.json").read_text()))
    norms = {env: float(np.linalg.norm(known_model_lqr(make_task(recipe, env)).K)) for env in set(runs.env)}
    print("\n".join(render_gains(gain_summary(runs, diagnostics, norms), norms)))


if __name__ == "__main__":
    main()
