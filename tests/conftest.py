"""Shared fixtures: real database URLs.

``pg_url`` creates a fresh PostgreSQL database per test on the server named by
``LQRREPRO_TEST_PG_URL`` (``.ci/run`` starts a throwaway one). Without that variable the test is
skipped, except under CI (``CI`` set), where a missing server is a failure.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

# before any test module imports NumPy, so that the kernel pin reaches it (lqrrepro.kernels)
import lqrrepro  # noqa: F401

PG_ENV = "LQRREPRO_TEST_PG_URL"


def _pg_server_url() -> str:
    url = os.environ.get(PG_ENV)
    if not url:
        if os.environ.get("CI"):
            pytest.fail(f"CI is set but {PG_ENV} is not: the PostgreSQL tests must run in CI")
        pytest.skip(
            f"{PG_ENV} not set (a PostgreSQL server URL, e.g. postgresql+psycopg://postgres@HOST/postgres)"
        )
    return url


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A PostgreSQL database of its own for this test, dropped afterwards."""
    from sqlalchemy import create_engine, make_url, text

    server = make_url(_pg_server_url())
    name = f"lqrrepro_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield server.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'lqrrepro.db'}"


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def any_db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """The test once on a SQLite file and once on a PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'lqrrepro.db'}"
    return request.getfixturevalue("pg_url")
