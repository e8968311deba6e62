"""The files of an export directory: what ``lqrrepro export`` writes and ``import``, ``--from-export`` and
``verify`` read (the format itself: ``store.transfer``'s module docstring), and how to open them: a file
that ``export --compress`` gzipped is read through :func:`find` and :func:`open_text` like a plain one."""

from __future__ import annotations

import gzip
import io
from pathlib import Path
from typing import IO

RUNS = "runs.csv"
"one row per run"
TEST_EPISODES = "test_episodes.csv"
"one row per test episode"
ATTEMPTS = "attempts.csv"
"one row per attempt: who ran it, where, with which code and libraries"
RECIPES = "recipes.jsonl"
"each run's recipe content, by its hash"
TRACES = "traces.jsonl"
"the kept traces of test episodes"
DIAGNOSTICS = "diagnostics.jsonl"
"the learner's diagnostics per attempt"
MANIFEST = "manifest.json"
"what the export holds, its schema and the exporting host"

COMPRESSIBLE = (TRACES, DIAGNOSTICS)
"""the files ``export --compress`` writes gzipped (``traces.jsonl.gz``): the JSON blobs, two thirds of a
campaign's export (a flyer -LD run's diagnostics hold one learned gain per refit); the CSVs stay text that
a reader can grep, diff and load anywhere"""
GZIP_SUFFIX = ".gz"


def find(directory: Path, name: str) -> Path:
    """Export file ``name`` in ``directory``: ``name`` itself, or ``name.gz`` where only that exists
    (``export --compress``); ``directory / name`` when neither does, for the caller's "missing" error."""
    plain = directory / name
    packed = directory / f"{name}{GZIP_SUFFIX}"
    return packed if not plain.exists() and packed.exists() else plain


def open_text(path: Path) -> IO[str]:
    """``path`` opened for reading text, through gzip where it is a ``.gz`` file."""
    if path.name.endswith(GZIP_SUFFIX):
        return gzip.open(path, "rt", encoding="utf-8", newline="")
    return path.open(encoding="utf-8", newline="")


def read_lines(directory: Path, name: str) -> list[str]:
    """The lines of export file ``name`` (plain or gzipped; see :func:`find`)."""
    with open_text(find(directory, name)) as f:
        return f.read().splitlines()


def create_text(directory: Path, name: str, *, compress: bool) -> IO[str]:
    """Export file ``name`` in ``directory`` opened for writing text: ``name.gz`` where ``compress`` (and
    ``name`` is one of :data:`COMPRESSIBLE`), else ``name``. The other form is removed, so a directory
    never holds both. Gzipped with no time in its header: the same rows give the same bytes, so a
    re-export of unchanged data leaves git nothing to commit."""
    compress = compress and name in COMPRESSIBLE
    path = directory / (f"{name}{GZIP_SUFFIX}" if compress else name)
    (directory / (name if compress else f"{name}{GZIP_SUFFIX}")).unlink(missing_ok=True)
    if not compress:
        return path.open("w", encoding="utf-8", newline="")
    # mtime 0: the header holds no time (its name is the file's own), so equal rows give equal bytes
    return io.TextIOWrapper(gzip.GzipFile(path, "wb", compresslevel=9, mtime=0), encoding="utf-8", newline="")
