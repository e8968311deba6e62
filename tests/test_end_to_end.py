"""One number followed from the learner to the table: queue, work, table, and the database itself.

The smoke recipe for one variant and task is queued and worked by a real worker process into a real
SQLite file; the table's end performance must equal the mean over seeds of each run's stored last test
return, read here with plain SQL (no lqrrepro code between the file and the number).
"""

from __future__ import annotations

import csv
import io
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from lqrrepro.analysis.stats import end_count
from lqrrepro.cli import app


def _cli(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


def test_the_tables_end_performance_is_the_mean_of_the_stored_last_test_returns(tmp_path: Path) -> None:
    db = tmp_path / "e2e.db"
    url = f"sqlite:///{db}"
    _cli("--db", url, "queue", "--recipe", "smoke", "--variant", "DQN", "--env", "pendulum")
    _cli("--db", url, "work", "-j", "1", "--checkpoint-dir", str(tmp_path / "ckpt"))
    table = _cli("--db", url, "table", "--recipe", "smoke", "--format", "csv", "--allow-partial")
    rows = {(r["variant"], r["env"]): r for r in csv.DictReader(io.StringIO(table))}
    cell = rows[("DQN", "pendulum")]

    with sqlite3.connect(db) as conn:
        runs = conn.execute(
            "SELECT run_id FROM runs WHERE variant = 'DQN' AND env = 'pendulum' AND state = 'done'"
        ).fetchall()
        last_returns = []
        for (run_id,) in runs:
            returns = [
                r for (r,) in conn.execute(
                    'SELECT "return" FROM test_episodes WHERE run_id = ? ORDER BY test_index', (run_id,)
                )
            ]  # fmt: skip
            assert end_count(len(returns)) == 1  # the smoke runs are short: "the last 10 %" is the last test
            last_returns.append(returns[-1])
    assert len(last_returns) == 2 == int(cell["n"])  # the smoke recipe's two seeds
    assert float(cell["end_mean"]) == pytest.approx(
        sum(last_returns) / len(last_returns), rel=1e-12, abs=1e-9
    )
