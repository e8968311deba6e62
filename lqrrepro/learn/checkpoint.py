"""Checkpoints of a cohort: one file per run, ``<checkpoint_dir>/<run key>.pt``, and the resume from them.

A file holds the complete learner state of one seed (:func:`seed_checkpoint`), so a resumed run continues
bit for bit and does not depend on which cohort it resumes in. Files are written atomically (temporary
file, fsync, rename). A file that cannot be used (corrupt, another format, another recipe, another
algorithm) is reported and that run starts over; it never stops the others.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from lqrrepro.envs import Task
from lqrrepro.learn.algorithm import CohortState, learner_tensors
from lqrrepro.learn.replay import Replay
from lqrrepro.paths import checkpoint_path
from lqrrepro.records import LearnerWarning

CHECKPOINT_FORMAT = 1

Checkpoint = dict[str, object]
"what torch.save writes: plain tensors, numbers, strings, lists and dicts (``weights_only`` loadable)"


def seed_checkpoint(state: CohortState, s: int, run_key: str, variant: str, env: str) -> Checkpoint:
    """The complete state of seed slot ``s`` as plain tensors and Python values.

    Layout: ``format``, ``run_key``, ``variant``, ``env``, ``seed``; ``learner`` (``'q_net/w0'``,
    ``'adam/m/w0'``, ``'updates'``, ... each the seed's slice); ``replay`` (its valid rows and ``total``);
    ``rng`` (numpy bit-generator states per stream); ``env_state``, ``ou_noise``; the counters of
    :attr:`CohortState.COUNTERS`; ``last_trace``, ``diagnostics``.
    """
    return {
        "format": CHECKPOINT_FORMAT,
        "run_key": run_key,
        "variant": variant,
        "env": env,
        "seed": state.seeds[s],
        "learner": {k: t[s].detach().cpu().clone() for k, t in learner_tensors(state.learner).items()},
        "replay": state.replay.seed_state(s),
        "rng": {name: gens[s].bit_generator.state for name, gens in state.rngs.items()},
        "env_state": torch.from_numpy(state.env_state[s].copy()),
        "ou_noise": torch.from_numpy(state.ou_noise[s].copy()),
        **{name: getattr(state, name)[s].item() for name in CohortState.COUNTERS},
        "last_trace": state.last_trace[s],
        "diagnostics": state.diagnostics[s],
    }


def write_atomic(obj: Checkpoint, path: Path) -> None:
    """torch.save to a temporary file, fsync, rename over ``path``, fsync the directory.

    The bytes are made in memory first, so a full disk shows as an ``OSError`` (ENOSPC) of the write,
    not as torch's error; the temporary file is removed then and ``path`` keeps its last good content.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def check_replay(rs: dict[str, Tensor], task: Task) -> None:
    """Raise ValueError unless the replay rows of a checkpoint have this task's widths."""
    for name, width in (("obs", task.obs_dim), ("next_obs", task.obs_dim), ("feat", task.feature_dim),
                        ("action", task.action_dim)):  # fmt: skip
        if rs[name].dim() != 2 or rs[name].shape[1] != width:
            raise ValueError(f"checkpoint replay field {name} has shape {tuple(rs[name].shape)}")
    n = rs["obs"].shape[0]
    for name in ("choice", "reward", "n_steps", "absorbing", "next_feat"):
        if rs[name].shape[0] != n:
            raise ValueError(f"checkpoint replay field {name} has {rs[name].shape[0]} rows, expected {n}")


def restore_seed(state: CohortState, s: int, ckpt: Checkpoint, run_key: str) -> None:
    """Check ``ckpt`` against slot s and copy it in; raises ValueError if incompatible.

    The replay memory is not copied here: the caller rebuilds the cohort memory from all seeds at once.
    """
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint format {ckpt.get('format')!r}, expected {CHECKPOINT_FORMAT}")
    if ckpt.get("run_key") != run_key:
        raise ValueError("checkpoint belongs to another recipe, variant, task or seed")
    tensors = learner_tensors(state.learner)
    saved = ckpt["learner"]
    if set(saved) != set(tensors):
        raise ValueError("checkpoint learner tensors do not match this algorithm")
    for k, t in tensors.items():
        if tuple(saved[k].shape) != tuple(t.shape[1:]) or saved[k].dtype != t.dtype:
            raise ValueError(
                f"checkpoint tensor {k} has shape {tuple(saved[k].shape)}, expected {tuple(t.shape[1:])}"
            )
    if tuple(ckpt["env_state"].shape) != state.env_state.shape[1:]:
        raise ValueError("checkpoint env state has the wrong shape")
    rngs = {name: np.random.Generator(np.random.PCG64()) for name in state.rngs}
    for name, g in rngs.items():
        g.bit_generator.state = ckpt["rng"][name]
    # every check passed: copy in
    with torch.no_grad():
        for k, t in tensors.items():
            t[s] = saved[k].to(t.device)
    for name, g in rngs.items():
        state.rngs[name][s] = g
    state.env_state[s] = ckpt["env_state"].numpy()
    state.ou_noise[s] = ckpt["ou_noise"].numpy()
    for name in CohortState.COUNTERS:
        getattr(state, name)[s] = ckpt[name] if name in ckpt else CohortState.LATER_COUNTERS[name]
    state.last_trace[s] = ckpt["last_trace"]
    state.diagnostics[s] = ckpt["diagnostics"]


def copy_slot(dst: CohortState, s: int, src: CohortState, t: int) -> None:
    """Overwrite slot s of ``dst`` with slot t of ``src`` (a fresh start after a bad checkpoint)."""
    a, b = learner_tensors(dst.learner), learner_tensors(src.learner)
    with torch.no_grad():
        for k in a:
            a[k][s] = b[k][t]
    for name in dst.rngs:
        dst.rngs[name][s] = src.rngs[name][t]
    for name in ("env_state", "ou_noise", *CohortState.COUNTERS):
        getattr(dst, name)[s] = getattr(src, name)[t]
    dst.last_trace[s] = None
    dst.diagnostics[s] = {}


class CohortCheckpoints:
    """The checkpoint files of one cohort's runs (``directory`` None: no checkpoints at all)."""

    def __init__(self, directory: str | Path | None, run_keys: Sequence[str], variant: str, env: str) -> None:
        self.directory = None if directory is None else Path(directory)
        self.run_keys = list(run_keys)
        self.variant, self.env = variant, env

    def path(self, s: int) -> Path:
        assert self.directory is not None
        return checkpoint_path(self.directory, self.run_keys[s])

    def resume(
        self, state: CohortState, task: Task, capacity: int, device: str,
        fresh: Callable[[int], CohortState], warn: Callable[[LearnerWarning], None],
    ) -> list[bool]:  # fmt: skip
        """Load every seed's checkpoint into ``state``; -> per slot, whether it resumed.

        A seed whose file is unusable is warned about and reset to ``fresh(slot)`` (a one-seed state).
        """
        resumed = [False] * len(state.seeds)
        if self.directory is None:
            return resumed
        replay_states: list[dict[str, Tensor] | None] = [None] * len(state.seeds)
        for s, seed in enumerate(state.seeds):
            path = self.path(s)
            if not path.exists():
                continue
            try:
                ckpt = torch.load(path, map_location="cpu", weights_only=True)
                check_replay(ckpt["replay"], task)
                restore_seed(state, s, ckpt, self.run_keys[s])
                replay_states[s] = ckpt["replay"]
                resumed[s] = True
            except Exception as e:  # noqa: BLE001 - any unreadable checkpoint means: start over
                why = f"checkpoint {path} is unusable ({type(e).__name__}: {e}); starting over"
                warn(LearnerWarning(int(seed), why))
                copy_slot(state, s, fresh(s), 0)
        if any(rs is not None for rs in replay_states):
            empty = Replay.empty(1, task.obs_dim, task.feature_dim, task.action_dim, capacity).seed_state(0)
            state.replay = Replay.from_seed_states(
                [rs if rs is not None else empty for rs in replay_states],
                task.obs_dim, task.feature_dim, task.action_dim, capacity, device,
            )  # fmt: skip
        return resumed

    def save(self, state: CohortState, which: np.ndarray, warn: Callable[[LearnerWarning], None]) -> None:
        """Write the checkpoints of the slots with ``which`` (S,) true. A full or failing disk is warned
        about and training goes on: the results still reach the sink, and the last good file is kept."""
        if self.directory is None:
            return
        for s in np.flatnonzero(which):
            path = self.path(s)
            try:
                write_atomic(seed_checkpoint(state, s, self.run_keys[s], self.variant, self.env), path)
            except OSError as e:
                why = (f"checkpoint {path} not written ({e.strerror or e}); "
                       "the last good checkpoint is kept and training goes on")  # fmt: skip
                warn(LearnerWarning(int(state.seeds[s]), why))
