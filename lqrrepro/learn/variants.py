"""The learning variants as data: each name is one row (algorithm, LQR embedding, dynamics).

The engine reads these fields; it never branches on a variant's name. A name is
``ALGORITHM[-LQR[-A | -IA]][-LD]``: ``-LQR`` alone is the capture embedding, ``-LQR-A`` the abstract LQR
action (DQN only), ``-LQR-IA`` the integrated LQR action, and ``-LD`` learned instead of known dynamics
(paper section 3; docs/fidelity.md's "Variants" rows say where the defaults differ from its text).
:data:`VARIANTS` holds the paper's twelve rows;
:func:`variant_from_parts` builds a row from its fields and refuses a combination the paper does not define
(DDPG with the abstract action).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

from lqrrepro.errors import LqrreproError

Algorithm = Literal["dqn", "ddpg"]
Embedding = Literal["none", "capture", "abstract", "integrated"]

ALGORITHMS: dict[str, str] = {"dqn": "DQN", "ddpg": "DDPG"}
EMBEDDINGS: dict[str, str] = {"none": "", "capture": "-LQR", "abstract": "-LQR-A", "integrated": "-LQR-IA"}
"embedding -> its part of the name"
DESCRIPTIONS: dict[str, str] = {
    "none": "no LQR",
    "capture": "LQR capture: the LQR acts inside the capture box, RL outside (sMDP transitions)",
    "abstract": "abstract LQR action: one more option [a = neutral, id = 1] that applies LQR(s)",
    "integrated": "integrated LQR action: LQR(s) as a state-dependent point of the action space",
}


class UnknownVariant(LqrreproError):
    """A variant name that is not in the registry."""


class Variant(NamedTuple):
    name: str
    algorithm: Algorithm
    embedding: Embedding
    learned_dynamics: bool

    def describe(self) -> str:
        """One line: what the row combines."""
        if self.embedding == "none":
            return f"{ALGORITHMS[self.algorithm]}, {DESCRIPTIONS['none']}"
        if self.learned_dynamics:
            dynamics = "learned dynamics (LLR at the goal, re-solved every learning episode)"
        else:
            dynamics = "known dynamics (solved once from the model)"
        return f"{ALGORITHMS[self.algorithm]} + {DESCRIPTIONS[self.embedding]}; {dynamics}"


def variant_from_parts(algorithm: str, embedding: str, learned_dynamics: bool) -> Variant:
    """The row combining ``algorithm`` x ``embedding`` x dynamics; raises for combinations the paper lacks."""
    if algorithm not in ALGORITHMS:
        raise UnknownVariant(f"unknown algorithm {algorithm!r}; valid: {', '.join(ALGORITHMS)}")
    if embedding not in EMBEDDINGS:
        raise UnknownVariant(f"unknown LQR embedding {embedding!r}; valid: {', '.join(EMBEDDINGS)}")
    if algorithm == "ddpg" and embedding == "abstract":
        raise UnknownVariant(
            "DDPG cannot use the abstract LQR action (-LQR-A): an abstract option needs a discrete action "
            "set, so the paper defines it for DQN only; use DDPG-LQR-IA (integrated action) or DQN-LQR-A"
        )
    if embedding == "none" and learned_dynamics:
        raise UnknownVariant("-LD (learned dynamics) needs an LQR embedding: -LQR, -LQR-A or -LQR-IA")
    name = ALGORITHMS[algorithm] + EMBEDDINGS[embedding] + ("-LD" if learned_dynamics else "")
    return Variant(name, algorithm, embedding, learned_dynamics)  # type: ignore[arg-type]


_ROWS: tuple[tuple[str, str, bool], ...] = (
    ("dqn", "none", False),
    ("dqn", "capture", False),
    ("dqn", "abstract", False),
    ("dqn", "integrated", False),
    ("dqn", "capture", True),
    ("dqn", "abstract", True),
    ("dqn", "integrated", True),
    ("ddpg", "none", False),
    ("ddpg", "capture", False),
    ("ddpg", "integrated", False),
    ("ddpg", "capture", True),
    ("ddpg", "integrated", True),
)
"the paper's twelve variants, in Table 1's order"

VARIANTS: dict[str, Variant] = {v.name: v for v in (variant_from_parts(*row) for row in _ROWS)}


def _decode(name: str) -> tuple[str, str, bool] | None:
    """Parse ``ALGORITHM[-LQR[-A|-IA]][-LD]`` into its parts, or None."""
    parts = name.strip().upper().split("-")
    algo = {"DQN": "dqn", "DDPG": "ddpg"}.get(parts[0])
    rest = parts[1:]
    learned = bool(rest) and rest[-1] == "LD"
    if learned:
        rest = rest[:-1]
    embedding = {(): "none", ("LQR",): "capture", ("LQR", "A"): "abstract", ("LQR", "IA"): "integrated"}.get(
        tuple(rest)
    )
    if algo is None or embedding is None:
        return None
    return algo, embedding, learned


def parse_variant(name: str) -> Variant:
    """The registry row of ``name`` (case-insensitive)."""
    for key, variant in VARIANTS.items():
        if key.lower() == name.strip().lower():
            return variant
    parts = _decode(name)
    if parts is not None:
        variant_from_parts(*parts)  # raises with the reason (e.g. DDPG with the abstract action)
    raise UnknownVariant(f"unknown variant {name!r}; valid: {', '.join(VARIANTS)}")
