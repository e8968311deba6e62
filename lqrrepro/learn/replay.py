"""Per-seed replay memories in one set of tensors shaped (S, capacity, ...).

Each seed has its own memory (its own fill count) and samples uniformly *with replacement* from it with
its own generator (GRL's ``agent/replay``, GRL c883b9e6 ``base/src/agents/replay.cpp``). ``capacity = 0``
is the paper's unbounded
memory: the tensors grow by doubling. Otherwise a seed's memory is a circular buffer that overwrites its
oldest transition (GRL's ``total % memory_size``).

A stored transition (one row):

| field | shape | meaning |
|---|---|---|
| ``obs`` | (n,) f64 | GRL observation where the transition started |
| ``feat`` | (f,) f32 | the network's view of ``obs`` |
| ``action`` | (m,) f64 | the action actually applied there, in action units |
| ``choice`` | () i64 | the option picked (DQN candidate index; the abstract id in ``-LQR-A``) |
| ``reward`` | () f32 | the reward, or the discounted reward sum of an sMDP transition |
| ``n_steps`` | () i64 | control steps the transition lasted (tau; gamma**tau in the target) |
| ``next_obs``, ``next_feat`` | | where it ended |
| ``absorbing`` | () bool | terminal absorbing: the target has no gamma term |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor


class Transitions(NamedTuple):
    """A minibatch per seed: every field has a leading (S, B)."""

    obs: Tensor
    feat: Tensor
    action: Tensor
    choice: Tensor
    reward: Tensor
    n_steps: Tensor
    next_obs: Tensor
    next_feat: Tensor
    absorbing: Tensor


FIELDS = Transitions._fields


def _field_specs(
    obs_dim: int, feature_dim: int, action_dim: int
) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
    return {
        "obs": ((obs_dim,), torch.float64),
        "feat": ((feature_dim,), torch.float32),
        "action": ((action_dim,), torch.float64),
        "choice": ((), torch.int64),
        "reward": ((), torch.float32),
        "n_steps": ((), torch.int64),
        "next_obs": ((obs_dim,), torch.float64),
        "next_feat": ((feature_dim,), torch.float32),
        "absorbing": ((), torch.bool),
    }


@dataclass
class Replay:
    """S replay memories. ``count[s]`` transitions of seed s are valid; ``total[s]`` were ever added."""

    data: dict[str, Tensor]
    "field -> (S, allocated, ...)"
    count: Tensor
    "(S,) int64"
    total: Tensor
    "(S,) int64"
    capacity: int
    "0: unbounded"

    @staticmethod
    def empty(
        S: int, obs_dim: int, feature_dim: int, action_dim: int, capacity: int = 0, device: str = "cpu"
    ) -> Replay:
        allocated = capacity if capacity > 0 else 1024
        data = {
            name: torch.zeros((S, allocated, *shape), dtype=dtype, device=device)
            for name, (shape, dtype) in _field_specs(obs_dim, feature_dim, action_dim).items()
        }
        zeros = torch.zeros(S, dtype=torch.int64, device=device)
        return Replay(data=data, count=zeros.clone(), total=zeros.clone(), capacity=capacity)

    @property
    def allocated(self) -> int:
        return self.data["obs"].shape[1]

    def _grow(self, needed: int) -> None:
        size = self.allocated
        while size < needed:
            size *= 2
        if size == self.allocated:
            return
        for name, t in self.data.items():
            bigger = torch.zeros((t.shape[0], size, *t.shape[2:]), dtype=t.dtype, device=t.device)
            bigger[:, : t.shape[1]] = t
            self.data[name] = bigger

    def add(self, mask: Tensor, rows: dict[str, Tensor]) -> None:
        """Append one transition for every seed with ``mask`` (S,) true; ``rows[field]`` is (S, ...)."""
        seeds = torch.nonzero(mask, as_tuple=True)[0]
        if seeds.numel() == 0:
            return
        if self.capacity > 0:
            pos = self.total[seeds] % self.capacity
        else:
            self._grow(int(self.count[seeds].max()) + 1)
            pos = self.count[seeds]
        for name in FIELDS:
            value = rows[name].to(device=self.data[name].device, dtype=self.data[name].dtype)
            self.data[name][seeds, pos] = value[seeds]
        self.total[seeds] += 1
        limit = self.capacity if self.capacity > 0 else torch.iinfo(torch.int64).max
        self.count[seeds] = torch.clamp(self.count[seeds] + 1, max=limit)

    def sample_indices(
        self, rngs: Sequence[np.random.Generator], mask: np.ndarray, shape: tuple[int, ...]
    ) -> Tensor:
        """(S, *shape) int64 uniform indices with replacement, seed s from ``rngs[s]``.

        Seeds with ``mask`` false draw nothing (their generator is untouched) and get index 0.
        """
        counts = self.count.cpu().numpy()
        out = np.zeros((len(rngs), *shape), dtype=np.int64)
        for s, rng in enumerate(rngs):
            if mask[s]:
                out[s] = rng.integers(0, counts[s], size=shape)
        return torch.from_numpy(out).to(self.count.device)

    def gather(self, index: Tensor) -> Transitions:
        """The transitions at ``index`` (S, B) of each seed's memory."""
        rows = torch.arange(index.shape[0], device=index.device).unsqueeze(1)  # (S, 1)
        return Transitions(**{name: self.data[name][rows, index] for name in FIELDS})

    # ---- per-seed views for checkpoints -------------------------------------------------------

    def seed_state(self, s: int) -> dict[str, Tensor]:
        """Seed s's memory as compact CPU tensors (only its valid rows)."""
        n = int(self.count[s])
        out = {name: self.data[name][s, :n].cpu().clone() for name in FIELDS}
        out["total"] = self.total[s].cpu().clone()
        return out

    @staticmethod
    def from_seed_states(
        states: Sequence[dict[str, Tensor]],
        obs_dim: int,
        feature_dim: int,
        action_dim: int,
        capacity: int = 0,
        device: str = "cpu",
    ) -> Replay:
        """Stack per-seed memories (from :meth:`seed_state`) into one cohort memory."""
        replay = Replay.empty(len(states), obs_dim, feature_dim, action_dim, capacity, device)
        counts = [int(st["obs"].shape[0]) for st in states]
        if capacity == 0:
            replay._grow(max(counts, default=0) + 1)
        for s, st in enumerate(states):
            n = counts[s]
            for name in FIELDS:
                replay.data[name][s, :n] = st[name].to(device)
            replay.count[s] = n
            replay.total[s] = int(st["total"])
        return replay
