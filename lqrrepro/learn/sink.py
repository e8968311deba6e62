"""Where the learner's results go: one :class:`TestRecord` per test episode, traces and diagnostics.

The learner only knows the :class:`Sink` protocol; the database of the store plugs in there.
:class:`JsonlSink` is the direct one: one JSON object per test episode (``TestRecord.row``:
``"return"`` is the key of ``return_``), traces and diagnostics in two sibling files.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

from lqrrepro.records import TestRecord

__all__ = ["JsonlSink", "ListSink", "NullSink", "Sink", "TestRecord", "read_jsonl_records"]


class Sink(Protocol):
    def write_records(self, records: list[TestRecord]) -> None: ...

    def write_diagnostics(self, seed: int, diag: dict[str, Any]) -> None: ...

    def write_trace(self, seed: int, test_index: int, trace: dict[str, list]) -> None: ...


class NullSink:
    """Discards everything."""

    def write_records(self, records: list[TestRecord]) -> None:
        pass

    def write_diagnostics(self, seed: int, diag: dict[str, Any]) -> None:
        pass

    def write_trace(self, seed: int, test_index: int, trace: dict[str, list]) -> None:
        pass


class ListSink:
    """Keeps everything in memory (tests, notebooks)."""

    def __init__(self) -> None:
        self.records: list[TestRecord] = []
        self.traces: dict[tuple[int, int], dict[str, list]] = {}
        self.diagnostics: dict[int, dict[str, Any]] = {}

    def write_records(self, records: list[TestRecord]) -> None:
        self.records.extend(records)

    def write_diagnostics(self, seed: int, diag: dict[str, Any]) -> None:
        self.diagnostics[seed] = diag

    def write_trace(self, seed: int, test_index: int, trace: dict[str, list]) -> None:
        self.traces[(seed, test_index)] = trace


class JsonlSink:
    """Appends one JSON object per test episode to ``path``.

    Traces go to ``<stem>.traces.jsonl`` and diagnostics to ``<stem>.diagnostics.jsonl`` beside it.
    ``extra`` (e.g. ``{"variant": "DQN", "env": "pendulum"}``) is added to every object. Each line is
    flushed as written, so a killed run leaves whole lines. The records and traces files hold each
    ``(seed, test_index)`` once: a seed that starts over (its checkpoint unusable) or a resume that
    re-tests writes its test episodes again, and those replace the earlier lines (the file is rewritten
    atomically then; appending is the common case).
    """

    def __init__(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.extra = dict(extra or {})
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._keys: dict[Path, set[tuple[int, int]]] = {}

    def _sibling(self, kind: str) -> Path:
        return self.path.with_name(f"{self.path.stem}.{kind}.jsonl")

    def _append(self, path: Path, objects: list[dict[str, Any]]) -> None:
        with path.open("a") as f:
            for obj in objects:
                f.write(json.dumps({**self.extra, **obj}) + "\n")
            f.flush()

    def _write_keyed(self, path: Path, objects: list[dict[str, Any]]) -> None:
        """Append objects keyed by (seed, test_index), replacing earlier lines with the same key."""
        if path not in self._keys:
            self._keys[path] = set(_jsonl_keys(path))
        keys = self._keys[path]
        new = {(o["seed"], o["test_index"]) for o in objects}
        if new & keys:
            kept = [
                line for line in path.read_text().splitlines() if line.strip() and _line_key(line) not in new
            ]
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("".join(f"{line}\n" for line in kept))
            tmp.replace(path)
        self._append(path, objects)
        keys |= new

    def write_records(self, records: list[TestRecord]) -> None:
        self._write_keyed(self.path, [r.row() for r in records])

    def write_diagnostics(self, seed: int, diag: dict[str, Any]) -> None:
        self._append(self._sibling("diagnostics"), [{"seed": seed, **diag}])

    def write_trace(self, seed: int, test_index: int, trace: dict[str, list]) -> None:
        self._write_keyed(self._sibling("traces"), [{"seed": seed, "test_index": test_index, **trace}])


def _line_key(line: str) -> tuple[int, int]:
    obj = json.loads(line)
    return (obj["seed"], obj["test_index"])


def _jsonl_keys(path: Path) -> list[tuple[int, int]]:
    if not path.exists():
        return []
    return [_line_key(line) for line in path.read_text().splitlines() if line.strip()]


def read_jsonl_records(path: str | Path) -> dict[tuple[int, int], dict[str, Any]]:
    """The records of a JSON-lines file, one per ``(seed, test_index)`` (the last one written wins)."""
    out: dict[tuple[int, int], dict[str, Any]] = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            obj = json.loads(line)
            out[(obj["seed"], obj["test_index"])] = obj
    return out
