"""Paths the user names (``export DIR``, ``--out``, ``--checkpoint-dir``): made, or one-line errors; and
where a run's checkpoint lives in a checkpoint directory."""

from __future__ import annotations

from pathlib import Path

from lqrrepro.errors import LqrreproError


def make_dir(path: Path, given: str) -> Path:
    """Create directory ``path`` with its parents (nothing if it exists) and return it; if it cannot be
    made (a file is in the way, no permission), a one-line :class:`LqrreproError` that starts with
    ``given``, how the user named it (e.g. ``"export /dev/null/x"``, ``"--out figures"``)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise LqrreproError(f"{given}: {path} is a file, not a directory") from None
    except OSError as e:
        raise LqrreproError(
            f"{given}: cannot make the directory {path} ({e.strerror or e}); give a directory you can write"
        ) from None
    return path


DEFAULT_CHECKPOINT_DIR = Path("checkpoints")
"where ``work``, ``submit`` and the worker pool keep per-run checkpoints unless told otherwise"


def checkpoint_path(directory: str | Path, run_key: str) -> Path:
    """Where a run's checkpoint lives: one file per run, named by its run key, so any cohort resumes it."""
    return Path(directory) / f"{run_key}.pt"
