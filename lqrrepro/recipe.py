"""Recipes: every parameter of a reproduction, loaded from TOML into frozen dataclasses.

A recipe file (``recipes/paper.toml``) is the single source of every environment constant, LQR
setting, learning hyper-parameter, run length and seed. Code never hard-codes a value a recipe
holds. The loader is strict: an unknown key, a missing key or a wrong type is a
:class:`RecipeError` that names the key and the file.

Overrides use dotted paths, ``--set flyer.obstacle=false`` or ``--set dqn.epsilon=0.1``; the value
is parsed as TOML (so ``[1, 2]``, ``true`` and ``0.5`` work) and falls back to a plain string.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple

from lqrrepro.errors import LqrreproError
from lqrrepro.learn.variants import parse_variant

RECIPES_DIR = Path(__file__).resolve().parent.parent / "recipes"
PACKAGED_RECIPES_DIR = Path(__file__).resolve().parent / "data" / "recipes"
PAPER_TASKS = ("pendulum", "cartpole", "flyer")
"the paper's tasks, in the order of its Table 1 columns (every task, these too, is a registered plug-in)"
TASK_HELP = f"task: {', '.join(PAPER_TASKS)}, or another registered one (docs/tasks.md)"
"the command-line help of a task argument (the registry is not read to print help)"


class RecipeError(LqrreproError):
    """A recipe file or override is malformed."""


# --------------------------------------------------------------------------------------------
# Task sections. Each physics field is a GRL constant (GRL c883b9e6 base/src/environments/*.cpp).
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LqrConfig:
    """The LQR of a task: linearisation at the goal and the quadratic cost."""

    Q: tuple[float, ...]
    "diagonal of the state cost, obs coordinates"
    R: tuple[float, ...]
    "diagonal of the action cost (0 allowed: DARE then falls back to GRL's iteration)"
    jacobian_step: float = 0.001
    "total central-difference step (+-jacobian_step/2 per coordinate)"
    dare_tolerance: float = 1e-3
    "fallback DARE iteration stops when sum|dX| drops below this (GRL's EPS)"
    dare_max_iterations: int = 1000
    "fallback DARE iteration cap"
    dare_method: str = "scipy"
    "'scipy': solve_discrete_are, GRL's iteration where it fails or R is singular; 'iteration': GRL's always"


@dataclass(frozen=True)
class CaptureConfig:
    """The capture box around the goal, in obs coordinates relative to the goal."""

    half_width: tuple[float, ...]
    "|obs - goal| <= half_width in every dimension means the LQR is in control"


@dataclass(frozen=True)
class ProtocolConfig:
    """Task-specific learning protocol: paper Table 3, and GRL's configs where the paper is silent (the
    rows of docs/fidelity.md "Recipe-wide")."""

    gamma: float
    "discount per control step"
    reward_scale: float
    "factor on the reward in the learning targets (returns are reported unscaled)"
    ou_sigma: tuple[float, ...]
    "DDPG Ornstein-Uhlenbeck noise std per action dimension, in action units"
    ddpg_target_interval: int
    "minibatch updates between DDPG soft target updates"
    threshold: float
    "rise-time threshold on the test return (this project's choice)"
    learning_episodes: int = 0
    "run length in learning episodes (0: use learning_steps)"
    learning_steps: int = 0
    "run length in learning steps (0: use learning_episodes)"
    discrete_steps: tuple[int, ...] = (3,)
    "points per action dimension of the uniform discretisation {min, ..., max}"
    rise_requires_full_episode: bool = False
    "analysis only: a test episode counts towards the rise only if it ran all steps_per_episode (flyer)"


@dataclass(frozen=True)
class PendulumConfig:
    """Pendulum swing-up (GRL dynamics/pendulum, task/pendulum/swingup)."""

    control_step: float
    integration_steps: int
    steps_per_episode: int
    inertia: float
    "J, kg m^2"
    mass: float
    "m, kg"
    gravity: float
    "g, m/s^2"
    length: float
    "l, m"
    damping: float
    "b, N m s/rad"
    torque_constant: float
    "K, N m/A"
    resistance: float
    "R, Ohm"
    action_max: tuple[float, ...]
    "|u| <= action_max, V"
    reward_state_weights: tuple[float, ...]
    "reward = -w0*angle_err^2 - w1*omega^2 - ..."
    reward_action_weights: tuple[float, ...]
    velocity_range: float
    "obs velocity range +-velocity_range (normalisation of the network input)"
    lqr: LqrConfig
    capture: CaptureConfig
    protocol: ProtocolConfig


@dataclass(frozen=True)
class CartPoleConfig:
    """Cart-pole swing-up (GRL dynamics/cart_pole, task/cart_pole/swingup)."""

    control_step: float
    integration_steps: int
    steps_per_episode: int
    gravity: float
    cart_mass: float
    pole_mass: float
    half_length: float
    "l, half the pole length, m"
    end_stop: float
    "|x| beyond which the cart is stopped (no penalty, no termination)"
    correct_dynamics: bool
    "false: GRL's centripetal term with theta in place of theta-dot (the paper's runs)"
    action_max: tuple[float, ...]
    reward_state_weights: tuple[float, ...]
    "reward = -(w . [x, angle_err, x_dot, omega]^2)"
    position_range: float
    velocity_range: float
    angular_velocity_range: float
    lqr: LqrConfig
    capture: CaptureConfig
    protocol: ProtocolConfig
    reward_action_weights: tuple[float, ...] = (0.0,)
    "reward -= w * F^2; GRL's swing-up has none (0), the paper's D = 1/15 would be 0.0666..."


@dataclass(frozen=True)
class FlyerConfig:
    """2d flyer with obstacle (GRL dynamics/flyer2d, task/flyer2d/regulator)."""

    control_step: float
    integration_steps: int
    steps_per_episode: int
    mass: float
    gravity: float
    arm_length: float
    "l, m (the inertia is m*l^2/3)"
    thrust_offset: float
    "thrust per side is thrust_offset + action, N"
    action_max: tuple[float, ...]
    wall: float
    "walls at |x| = wall and |y| = wall stop outward motion"
    area: float
    "leaving |x| < area, |y| < area ends the episode (non-absorbing)"
    obstacle: bool
    obstacle_low: tuple[float, float]
    "obstacle slab lower corner (x, y), strict inequalities"
    obstacle_high: tuple[float, float]
    start: tuple[float, ...]
    "mean learning start and exact test start [x, y, theta, x_dot, y_dot, theta_dot]"
    start_stddev: tuple[float, ...]
    "std of the learning start"
    reward_state_weights: tuple[float, ...]
    "q of GRL's regulator reward (the 0.5 factor is part of the reward, not of q)"
    reward_action_weights: tuple[float, ...]
    velocity_range: float
    angular_velocity_range: float
    lqr: LqrConfig
    capture: CaptureConfig
    protocol: ProtocolConfig
    position_range: float = 1.0
    "obs x, y normalisation range +-position_range (the network sees x / position_range)"
    exit_absorbing: bool = False
    "leaving the area is terminal absorbing (GRL before d4f267d7); false: bootstrapped (GRL at paper time)"
    feature_scaling: Literal["signed", "unsigned"] = "signed"
    """how the networks see the observation: "signed" is GRL's cfg/flyer2d/ddpg_obstacle.yaml projector
    (normalizing signed: 1, geometric normalized: -1): [x, y, sin, cos, velocities] in [-1, 1]; "unsigned" is
    the pattern of GRL's DQN configs (cfg/pendulum/replay_q_tensorflow_sincos.yaml: signed: 0, normalized: 1):
    every range mapped to [0, 1] and the angle read as sin/cos of (theta + pi). GRL has no flyer DQN config"""


@typing.runtime_checkable
class TaskConfig(typing.Protocol):
    """What lqrrepro reads from every task section; a task's own config dataclass adds its constants.

    The registry (``lqrrepro.envs.registry.SECTION_FIELDS``) checks a plug-in's config class has these.
    """

    control_step: float
    "seconds per control step"
    integration_steps: int
    "RK4 sub-steps per control step"
    steps_per_episode: int
    "episode length in control steps"
    action_max: tuple[float, ...]
    "|u_j| <= action_max[j]"
    lqr: LqrConfig
    capture: CaptureConfig
    protocol: ProtocolConfig


class RunLength(NamedTuple):
    """How long a run of a task learns: exactly one of ``episodes`` and ``steps`` is nonzero.

    The learner stops on ``episodes`` or ``steps``; progress, estimates and ``status`` count
    ``expected_steps`` (and ``learning_time``, in the task's seconds)."""

    episodes: int
    "learning episodes (0: the run is step-limited)"
    steps: int
    "learning steps (0: the run is episode-limited)"
    expected_steps: int
    "learning steps of a whole run (episodes x steps per episode for episode-limited runs)"
    control_step: float
    "seconds per control step of the task"

    @property
    def learning_time(self) -> float:
        """Seconds of learning time of a whole run: ``expected_steps`` x ``control_step``."""
        return self.expected_steps * self.control_step


def run_length(task: TaskConfig) -> RunLength:
    """The run length of ``task``'s protocol (the loader refuses a recipe that sets both)."""
    p = task.protocol
    if p.learning_episodes > 0:
        return RunLength(
            p.learning_episodes, 0, p.learning_episodes * task.steps_per_episode, task.control_step
        )
    return RunLength(0, p.learning_steps, p.learning_steps, task.control_step)


def run_length_overrides(env: str, *, episodes: int | None = None, steps: int | None = None) -> list[str]:
    """The ``--set`` items that give a run of ``env`` ``episodes`` learning episodes or ``steps`` learning
    steps (``lqrrepro run --episodes/--steps``; neither: none). Both, or a count below 1, is a one-line
    :class:`RecipeError`."""
    if episodes is not None and steps is not None:
        raise RecipeError("give --episodes or --steps, not both")
    for flag, value in (("--episodes", episodes), ("--steps", steps)):
        if value is not None and value < 1:
            raise RecipeError(f"{flag} {value}: the run length must be a positive integer, e.g. {flag} 100")
    if episodes is not None:
        return [f"{env}.protocol.learning_episodes={episodes}", f"{env}.protocol.learning_steps=0"]
    if steps is not None:
        return [f"{env}.protocol.learning_steps={steps}", f"{env}.protocol.learning_episodes=0"]
    return []


def _check_task(task: TaskConfig, source: str, prefix: str) -> None:
    """What a task section's types cannot say: one run length, one discretisation count per action."""
    p, where = task.protocol, f"{prefix}protocol"
    for name in ("learning_episodes", "learning_steps"):
        if getattr(p, name) < 0:
            raise RecipeError(
                f"{source}: {where}.{name} must be >= 0 (0: use the other), found {getattr(p, name)}"
            )
    if p.learning_episodes > 0 and p.learning_steps > 0:
        raise RecipeError(
            f"{source}: {where} sets both learning_episodes ({p.learning_episodes}) and learning_steps "
            f"({p.learning_steps}); set one of them and the other to 0"
        )
    m = len(task.action_max)
    if len(p.discrete_steps) != m:
        raise RecipeError(
            f"{source}: {where}.discrete_steps must have {m} {'entry' if m == 1 else 'entries'} (one per "
            f"action dimension), found {list(p.discrete_steps)}"
        )


# --------------------------------------------------------------------------------------------
# Algorithm sections.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetworkConfig:
    hidden: tuple[int, ...] = (400, 300)
    "hidden layer widths (ReLU)"
    matmul_precision: Literal["fp32", "bf16"] = "fp32"
    "what the networks' matrix products compute in; bf16 (opt-in) keeps fp32 weights and Adam state"


@dataclass(frozen=True)
class ReplayConfig:
    capacity: int = 0
    "0: unbounded (the paper's infinity); otherwise a circular buffer of this size"
    batch_size: int = 16
    updates_per_step: int = 4
    "minibatch updates per environment step"


@dataclass(frozen=True)
class DqnConfig:
    learning_rate: float = 1e-3
    target_interval: int = 1000
    "minibatch updates between hard target copies"
    warmup_transitions: int = 1
    "transitions in memory before the first update"
    epsilon: float = 0.05


@dataclass(frozen=True)
class DdpgConfig:
    critic_learning_rate: float = 1e-3
    actor_learning_rate: float = 1e-4
    tau: float = 0.01
    "soft target update factor"
    warmup_transitions: int = 1000
    ou_theta: float = 0.15
    epsilon: float = 0.05
    "epsilon-greedy choice between mu(s) and LQR(s) in DDPG-LQR-IA"
    target_init: Literal["grl", "copy"] = "grl"
    "'grl': each target its own Glorot init blended once, tau theta + (1 - tau) theta'; 'copy': exact copies"


@dataclass(frozen=True)
class AdamConfig:
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8


@dataclass(frozen=True)
class EmbeddingConfig:
    capture_terminal_absorbing: bool = True
    "true: an episode ending inside the capture box is terminal absorbing (paper); false: GRL's bootstrap"
    abstract_neutral_action: float = 0.0
    "cartesian part of the abstract LQR action in the Q input (with ``abstract_action_slot = neutral``)"
    abstract_action_slot: Literal["neutral", "lqr"] = "neutral"
    """what the abstract LQR option puts in the Q input's action slot: neutral, the constant
    ``abstract_neutral_action`` (decisions.md); lqr, the action LQR(s) it executes (GRL's
    ``discretizer/split`` with ``identify``; the neutral constant while an -LD LQR is unsolved)"""


@dataclass(frozen=True)
class LearnedDynamicsConfig:
    memory: int = 10_000
    "learning transitions kept for the LLR (which ones: memory_rule)"
    memory_rule: Literal["relevance", "recent"] = "relevance"
    """relevance: GRL's sample store (a transition within sqrt(min_relevance) of its nearest stored one is
    dropped; a full memory keeps the ``memory`` most relevant, relevance = squared distance to the nearest
    stored input when it arrived); recent: a ring buffer of the ``memory`` most recent (lqrrepro before
    7d26217)"""
    min_relevance: float = 1e-6
    "relevance: a transition whose squared distance to its nearest stored one is at most this is dropped"
    neighbors: int = 64
    locality: float = 0.5
    "w_i = sqrt(exp(-locality * d_i^2 / h^2))"
    ridge: float = 1e-5
    "Tikhonov regularisation"
    intercept: bool = True
    "true: the paper's equation (intercept column fitted with the slope); false: GRL's Jacobian"
    zero_gain_random: bool = True
    """true: an all-zero gain counts as no gain, so the LQR action stays uniformly random (GRL's
    state_feedback tests the gains' values); false: a refit whose gain is zero is applied (lqrrepro
    before 7d26217, under which the LQR never leaves u = u_ff when every neighbour has the query's action)"""


@dataclass(frozen=True)
class ProtocolShared:
    test_interval: int = 10
    "a greedy test episode after every test_interval learning episodes"
    trace_every: int = 10
    "keep the full trace of every trace_every-th test episode (and always the last)"
    checkpoint_interval_s: float = 300.0
    rise_at: Literal["first", "last"] = "last"
    "analysis only: the rise is dated at the first or the last (third) of the consecutive tests above"


@dataclass(frozen=True)
class SweepConfig:
    variants: tuple[str, ...]
    envs: tuple[str, ...]
    seeds: int
    "seeds 0 .. seeds-1"
    max_attempts: int = 3


@dataclass(frozen=True)
class Recipe:
    name: str
    sweep: SweepConfig
    task_sections: tuple[tuple[str, TaskConfig], ...] = ()
    """(task name, its section) for every task section of the recipe, in the tasks' order; in the file and
    in :meth:`to_dict` each is a top-level table named after its task (``[pendulum]``), and
    ``recipe.pendulum`` reads it"""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    adam: AdamConfig = field(default_factory=AdamConfig)
    dqn: DqnConfig = field(default_factory=DqnConfig)
    ddpg: DdpgConfig = field(default_factory=DdpgConfig)
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    learned_dynamics: LearnedDynamicsConfig = field(default_factory=LearnedDynamicsConfig)
    protocol: ProtocolShared = field(default_factory=ProtocolShared)
    source: str = ""
    "the file the recipe was read from (not part of the content hash)"

    def __getattr__(self, name: str) -> TaskConfig:
        # Only reached when normal lookup fails: a task section by its name (recipe.flyer).
        for env, section in self.__dict__.get("task_sections", ()):
            if env == name:
                return section
        raise AttributeError(f"{type(self).__name__} has no attribute or task section {name!r}")

    @property
    def tasks(self) -> dict[str, TaskConfig]:
        """The recipe's task sections by task name, in the tasks' order."""
        return dict(self.task_sections)

    def task(self, env: str) -> TaskConfig:
        """The config section of task ``env`` (one the recipe has a section for)."""
        sections = self.tasks
        if env not in sections:
            from lqrrepro.envs.registry import task_names

            hint = (
                f" (a registered task; recipe {self.name} has no [{env}] section)"
                if env in task_names()
                else ""
            )
            raise RecipeError(f"unknown task {env!r}; valid: {', '.join(sections)}{hint}")
        return sections[env]

    def to_dict(self) -> dict[str, Any]:
        """The recipe as plain data: the shared sections and each task's section under its name."""
        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name == "source":
                continue
            if f.name == "task_sections":
                d.update((env, dataclasses.asdict(section)) for env, section in self.task_sections)
            else:
                value = getattr(self, f.name)
                d[f.name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
        return d

    def run_content(self, variant: str, env: str) -> dict[str, Any]:
        """The recipe content that affects a run of (variant, env): the shared sections and that task.

        Fields that only analysis reads (:data:`ANALYSIS_ONLY_FIELDS`) are left out, and a field added
        after run keys were first issued enters only where it can change the run
        (:data:`LATER_FIELDS`), so a database's runs keep their keys across lqrrepro versions.
        """
        d = self.to_dict()
        content = {k: v for k, v in d.items() if k not in (*self.tasks, "sweep", "name")}
        # How often a run checkpoints does not change its result (resume is bit-identical).
        content["protocol"] = {k: v for k, v in d["protocol"].items() if k != "checkpoint_interval_s"}
        content["task"] = d[env]
        algorithm = variant.split("-", 1)[0].lower()
        kinds = {algorithm, f"{algorithm}-ld"} if variant.upper().endswith("-LD") else {algorithm}
        for path in ANALYSIS_ONLY_FIELDS:
            _drop_path(content, path)
        legacy_memory = get_path(content, "learned_dynamics.memory_rule") == "recent"
        abstract = parse_variant(variant).embedding == "abstract"
        for path, (legacy, algorithms) in LATER_FIELDS.items():
            # a field enters only the keys of runs that read it
            unused = (path == "learned_dynamics.min_relevance" and legacy_memory) or (
                path == "embedding.abstract_action_slot" and not abstract
            )
            if kinds.isdisjoint(algorithms) or get_path(content, path) == legacy or unused:
                _drop_path(content, path)
        content["variant"] = variant
        content["env"] = env
        return content

    def run_key(self, variant: str, env: str, seed: int) -> str:
        """A stable hash of everything that decides a run's result (not the recipe's name)."""
        return _content_key({**self.run_content(variant, env), "seed": seed})

    def cohort_key(self, variant: str, env: str) -> str:
        """Runs with the same cohort key may be trained together in one lockstep cohort."""
        return _content_key(self.run_content(variant, env))

    @classmethod
    def from_dict(cls, raw: dict[str, Any], source: str = "<dict>") -> Recipe:
        """Build and validate a recipe from a plain dict (``to_dict``'s output, or stored JSON)."""
        return dataclasses.replace(_build_recipe(raw, source), source=source)

    def replace(self, overrides: dict[str, Any]) -> Recipe:
        """A copy with dotted-path overrides applied and validated."""
        raw = self.to_dict()
        for path, value in overrides.items():
            _set_path(raw, path, value, self.source or "<recipe>")
        recipe = _build_recipe(raw, self.source or "<recipe>")
        return dataclasses.replace(recipe, source=self.source)


ANALYSIS_ONLY_FIELDS: tuple[str, ...] = (
    "protocol.rise_at",
    "task.protocol.rise_requires_full_episode",
)
"run-content paths (``task`` = the run's task section) that decide statistics, not training"

LATER_FIELDS: dict[str, tuple[Any, tuple[str, ...]]] = {
    "ddpg.target_init": ("copy", ("ddpg",)),
    "task.exit_absorbing": (False, ("dqn", "ddpg")),
    "network.matmul_precision": ("fp32", ("dqn", "ddpg")),
    "task.feature_scaling": ("signed", ("dqn", "ddpg")),
    "learned_dynamics.zero_gain_random": (False, ("dqn-ld", "ddpg-ld")),
    "learned_dynamics.memory_rule": ("recent", ("dqn-ld", "ddpg-ld")),
    "learned_dynamics.min_relevance": (None, ("dqn-ld", "ddpg-ld")),
    "embedding.abstract_action_slot": ("neutral", ("dqn", "dqn-ld")),
}
"""run-content path -> (the value that behaves as before the field existed, the algorithms it changes).

A field added to the recipe after run keys were first issued (lqrrepro 0.1.0) enters a run's key only
for those algorithms (``dqn-ld``: DQN's learned-dynamics variants only) and only when its value differs
from the old behaviour: a DQN run's key ignores ``ddpg.target_init``, and a DDPG run with
``target_init = "copy"`` keeps the key it had before. ``learned_dynamics.min_relevance`` (legacy None: it
did not exist) enters only with the relevance memory, which reads it, and ``embedding.abstract_action_slot``
only the abstract-action variants' keys (DQN-LQR-A, DQN-LQR-A-LD). Every
new training field must be listed here (tests/test_recipe.py checks the paper recipe's DQN keys)."""


def get_path(tree: dict[str, Any], path: str) -> Any:
    """The value at dotted ``path`` of a recipe dict (``Recipe.to_dict()``), or None where it has none."""
    node: Any = tree
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _drop_path(tree: dict[str, Any], path: str) -> None:
    *parents, leaf = path.split(".")
    node: Any = tree
    for part in parents:
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(node, dict):
        node.pop(leaf, None)


def _content_key(content: dict[str, Any]) -> str:
    """The first 24 hex digits of the SHA-256 of ``content`` as compact, key-sorted JSON: run and cohort
    keys (their values are pinned by tests/test_grid.py)."""
    blob = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


# --------------------------------------------------------------------------------------------
# Loading.
# --------------------------------------------------------------------------------------------


def resolve_recipe_path(name_or_path: str | Path) -> Path:
    """A recipe by file path, or by name (``paper``) in the project's or the package's recipes/."""
    p = Path(name_or_path)
    for candidate in (p, p.with_name(f"{p.name}.toml")):
        if candidate.is_file():
            return candidate
    for base in (RECIPES_DIR, PACKAGED_RECIPES_DIR):
        for candidate in (base / p.name, base / f"{p.name}.toml"):
            if candidate.is_file():
                return candidate
    raise RecipeError(f"recipe {str(name_or_path)!r} not found (a .toml file path, or a name in recipes/)")


def recipe_from_content(content: str) -> Recipe:
    """Rebuild the recipe a run was queued with from its stored JSON (validated like a file)."""
    try:
        raw = json.loads(content)
    except json.JSONDecodeError as e:
        raise RecipeError(f"stored recipe is not valid JSON: {e}") from None
    return Recipe.from_dict(raw, "<database>")


def load_recipe(name_or_path: str | Path = "paper", overrides: list[str] | None = None) -> Recipe:
    """Load and validate a recipe, then apply ``key=value`` overrides."""
    path = resolve_recipe_path(name_or_path)
    if (
        path.suffix == ".json"
    ):  # a resolved recipe as stored with runs (Recipe.to_dict(), e.g. beside exports)
        try:
            raw = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise RecipeError(f"recipe {path}: not a readable JSON recipe: {e}") from None
    else:
        raw = _read_with_base(path, seen=())
    # The file alone first, so that its own mistakes are blamed on it; then all overrides together (some
    # are valid only with others, e.g. a new sweep env and its section).
    recipe = _build_recipe(raw, str(path))
    if overrides:
        items = [(item, *parse_override(item)) for item in overrides]
        file_raw = copy.deepcopy(raw)
        for item, key, value in items:
            _set_path(raw, key, value, f"override {item!r} on {path}")
        try:
            recipe = _build_recipe(raw, str(path))
        except RecipeError:
            _blame_override(file_raw, items, path)
            raise
    return dataclasses.replace(recipe, source=str(path))


def _blame_override(raw: dict[str, Any], items: list[tuple[str, str, Any]], path: Path) -> None:
    """Raise the error of the first override after which the recipe no longer builds, named after it
    (``override 'k=v' on FILE: ...``): the user mistyped that ``--set`` item, not the file."""
    for item, key, value in items:
        _set_path(raw, key, value, str(path))
        _build_recipe(raw, f"override {item!r} on {path}")


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise RecipeError(f"recipe {path}: not valid TOML: {e}") from None
    except OSError as e:
        raise RecipeError(f"recipe {path}: cannot read: {e.strerror}") from None


def _read_with_base(path: Path, seen: tuple[Path, ...]) -> dict[str, Any]:
    """A recipe's raw tables; ``extends = "paper"`` starts from that recipe and overrides its keys."""
    raw = _read_toml(path)
    base = raw.pop("extends", None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise RecipeError(f"{path}: extends must be a recipe name or path, found {base!r}")
    base_path = resolve_recipe_path(base if Path(base).is_absolute() else path.parent / base)
    if base_path.resolve() in seen or base_path.resolve() == path.resolve():
        raise RecipeError(f"{path}: extends {base!r} forms a cycle")
    merged = _read_with_base(base_path, (*seen, path.resolve()))
    _deep_merge(merged, raw)
    return merged


def _deep_merge(into: dict[str, Any], other: dict[str, Any]) -> None:
    for key, value in other.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _deep_merge(into[key], value)
        else:
            into[key] = value


def parse_override(item: str) -> tuple[str, Any]:
    """``'a.b=1'`` -> ``('a.b', 1)``; the value is TOML, else a plain string."""
    if "=" not in item:
        raise RecipeError(f"override {item!r} is not of the form path.to.key=value")
    key, text = item.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    return key, value


def _set_path(raw: dict[str, Any], path: str, value: Any, source: str) -> None:
    parts = path.split(".")
    node = raw
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise RecipeError(f"{source}: {'.'.join(parts[: i + 1])} is not a table")
        node = nxt
    node[parts[-1]] = value


def _build(cls: type, raw: Any, source: str, prefix: str) -> Any:
    where = prefix.rstrip(".") or "top level"
    if not isinstance(raw, dict):
        raise RecipeError(f"{source}: {where} must be a table, found {type(raw).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    for key in raw:
        if key not in fields:
            raise RecipeError(
                f"{source}: unknown key {prefix + key!r}; valid keys here: {', '.join(sorted(fields))}"
            )
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{prefix}{name}"
        if name not in raw:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise RecipeError(f"{source}: missing key {key!r}")
        values[name] = _coerce(hints[name], raw[name], source, key)
    return cls(**values)


RESERVED_SECTIONS: frozenset[str] = frozenset(
    {"extends", "tasks"} | {f.name for f in dataclasses.fields(Recipe)}
)
"top-level recipe names that are not task sections (a task may not be called so)"


def _build_recipe(raw: Any, source: str) -> Recipe:
    """A :class:`Recipe` from raw tables: the shared sections by field, a task's by its config class.

    Each top-level table named after a registered task is built with that task's ``config_class``; every
    env of ``sweep.envs`` must have one.
    """
    from lqrrepro.envs.registry import task_classes

    if not isinstance(raw, dict):
        raise RecipeError(f"{source}: top level must be a table, found {type(raw).__name__}")
    classes = task_classes()
    shared = {k: v for k, v in raw.items() if k not in classes}
    shared_fields = {f.name for f in dataclasses.fields(Recipe)} - {"source", "task_sections"}
    for key in shared:
        if key not in shared_fields:
            valid = ", ".join(sorted(shared_fields | set(classes)))
            raise RecipeError(f"{source}: unknown key {key!r}; valid keys here: {valid}")
    sections = []
    for env, cls in classes.items():
        if env in raw:
            section = _build(cls.config_class, raw[env], source, f"{env}.")
            _check_task(section, source, f"{env}.")
            sections.append((env, section))
    recipe = _build(Recipe, shared, source, "")
    recipe = dataclasses.replace(recipe, task_sections=tuple(sections))
    for env in recipe.sweep.envs:
        if env not in recipe.tasks:
            known = (
                ""
                if env in classes
                else f" (no task {env!r} is registered; registered: {', '.join(classes)})"
            )
            raise RecipeError(f"{source}: sweep.envs names {env!r}, which has no section{known}")
    return recipe


def _coerce(tp: Any, value: Any, source: str, key: str) -> Any:
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, source, f"{key}.")
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise RecipeError(f"{source}: {key} must be a list, found {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise RecipeError(f"{source}: {key} must have {len(args)} entries, found {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_coerce(a, v, source, f"{key}[{i}]") for i, (a, v) in pairs)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            valid = ", ".join(repr(c) for c in choices)
            raise RecipeError(f"{source}: {key} must be one of {valid}, found {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        raise RecipeError(f"{source}: {key}: union types are not supported in recipes")
    if tp is bool:
        if not isinstance(value, bool):
            raise RecipeError(f"{source}: {key} must be true or false, found {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise RecipeError(f"{source}: {key} must be an integer, found {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise RecipeError(f"{source}: {key} must be a number, found {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise RecipeError(f"{source}: {key} must be a string, found {value!r}")
        return value
    raise RecipeError(f"{source}: {key}: unsupported type {tp}")
