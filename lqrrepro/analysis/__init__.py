"""Results: the statistics of Table 1, the table itself, the comparison with the paper, the figures.

Pure functions over pandas frames (one row per test episode: ``run_id, variant, env, seed, test_index,
learning_time, return``); nothing here reads the database or writes files (the commands in
``lqrrepro/commands/{table,compare,figures}.py`` do).

- :mod:`lqrrepro.analysis.stats`: rise time, end performance, mean and 95 % CI, censoring, the bold rule.
- :mod:`lqrrepro.analysis.table`: Table 1 in the paper's layout as LaTeX, Markdown or CSV.
- :mod:`lqrrepro.analysis.compare`: ours vs the published table; the paper's claims as data, decided.
- :mod:`lqrrepro.analysis.figures`: Figure 3 (learning curves) and Figures 1-2 (2d-flyer state evolution).
- :mod:`lqrrepro.analysis.run_summary`: the per-seed lines ``lqrrepro run`` prints (last test, rise).

This package module itself imports nothing, so the CLI can name the table formats without pandas.
"""

FORMATS = ("latex", "markdown", "csv")
"the formats of ``lqrrepro table`` (:func:`lqrrepro.analysis.table.render_table`)"
