"""The learning variants as data: each name is one row (algorithm, LQR embedding, dynamics).

The engine reads these fields; it never branches on a variant's name. Issue 4 adds the LQR rows
(capture, abstract, integrated; known or learned dynamics) to :data:`VARIANTS`; until the embeddings
exist, only rows with ``embedding == "none"`` are marked ``implemented``.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

from lqrrepro.errors import LqrreproError

Algorithm = Literal["dqn", "ddpg"]
Embedding = Literal["none", "capture", "abstract", "integrated"]


class UnknownVariant(LqrreproError):
    """A variant name that is not in the registry (or not implemented yet)."""


class Variant(NamedTuple):
    name: str
    algorithm: Algorithm
    embedding: Embedding
    learned_dynamics: bool
    implemented: bool = True


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("DQN", "dqn", "none", False),
        Variant("DDPG", "ddpg", "none", False),
    )
}


def parse_variant(name: str) -> Variant:
    """The registry row of ``name`` (case-insensitive)."""
    for key, variant in VARIANTS.items():
        if key.lower() == name.strip().lower():
            if not variant.implemented:
                raise UnknownVariant(f"variant {key!r} is not implemented yet")
            return variant
    raise UnknownVariant(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
