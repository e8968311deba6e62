"""The recipe loader: strict keys and types, named errors, --set overrides."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from lqrrepro.errors import LqrreproError
from lqrrepro.recipe import RECIPES_DIR, RecipeError, load_recipe, parse_override

PAPER = (RECIPES_DIR / "paper.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "edited.toml"
    path.write_text(text)
    return path


def _edit(old: str, new: str) -> str:
    assert PAPER.count(old) >= 1, f"paper.toml no longer contains {old!r}"
    return PAPER.replace(old, new, 1)


def test_paper_recipe_loads_with_the_decided_lqr_costs():
    r = load_recipe("paper")
    assert r.pendulum.lqr.Q == (5.0, 0.1) and r.pendulum.lqr.R == (1.0,)
    assert r.cartpole.lqr.Q == (2.0, 1.0, 0.1, 0.1) and r.cartpole.lqr.R == (0.0,)
    assert r.flyer.lqr.Q == (1.0, 1.0, 1.0, 0.0, 0.0, 0.0) and r.flyer.lqr.R == (1.0, 1.0)
    for env in ("pendulum", "cartpole", "flyer"):
        lqr = r.task(env).lqr
        assert (lqr.jacobian_step, lqr.dare_tolerance, lqr.dare_max_iterations) == (0.001, 1e-3, 1000)
        assert lqr.dare_method == "scipy"
    assert r.source.endswith("paper.toml")


def test_misspelt_key_names_the_key_and_the_file(tmp_path):
    path = _write(tmp_path, _edit("jacobian_step = 0.001", "jacobian_stp = 0.001"))
    with pytest.raises(RecipeError) as e:
        load_recipe(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "'pendulum.lqr.jacobian_stp'" in msg
    assert "jacobian_step" in msg  # the valid keys are listed
    assert "\n" not in msg


def test_wrong_type_names_the_key(tmp_path):
    path = _write(tmp_path, _edit("steps_per_episode = 100", 'steps_per_episode = "100"'))
    with pytest.raises(RecipeError, match=re.escape("pendulum.steps_per_episode must be an integer")):
        load_recipe(path)
    path = _write(tmp_path, _edit("obstacle = true", "obstacle = 1"))
    with pytest.raises(RecipeError, match=re.escape("flyer.obstacle must be true or false, found 1")):
        load_recipe(path)


def test_missing_field_names_the_key_and_the_file(tmp_path):
    path = _write(tmp_path, _edit("control_step = 0.05\n", ""))  # the cart-pole's (first 0.05)
    with pytest.raises(RecipeError) as e:
        load_recipe(path)
    assert str(path) in str(e.value)
    assert "missing key 'cartpole.control_step'" in str(e.value)


def test_unknown_section(tmp_path):
    path = _write(tmp_path, PAPER + "\n[pendulm]\nmass = 1.0\n")
    with pytest.raises(RecipeError, match=r"unknown key 'pendulm'; valid keys here: .*pendulum"):
        load_recipe(path)


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(RecipeError, match="not valid TOML"):
        load_recipe(_write(tmp_path, PAPER + "\n[[[\n"))
    with pytest.raises(RecipeError, match="not found"):
        load_recipe(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    ("item", "key", "value"),
    [
        ("flyer.obstacle=false", "flyer.obstacle", False),
        ("pendulum.lqr.Q=[5,0.01]", "pendulum.lqr.Q", [5, 0.01]),
        ("cartpole.lqr.R=[0.0044444]", "cartpole.lqr.R", [0.0044444]),
        ("dqn.epsilon = 0.1", "dqn.epsilon", 0.1),
        ("name=my run", "name", "my run"),  # not TOML: a plain string
        ("a.b=x=y", "a.b", "x=y"),
    ],
)
def test_parse_override(item, key, value):
    assert parse_override(item) == (key, value)


def test_parse_override_without_equals_is_an_error():
    with pytest.raises(RecipeError, match="not of the form path.to.key=value"):
        parse_override("flyer.obstacle")


def test_overrides_apply_and_are_validated():
    overrides = ["pendulum.lqr.Q=[5,0.01]", "cartpole.lqr.R=[0.0044444]", "flyer.obstacle=false"]
    r = load_recipe("paper", overrides)
    assert r.pendulum.lqr.Q == (5.0, 0.01)
    assert r.cartpole.lqr.R == (0.0044444,)
    assert r.flyer.obstacle is False
    assert r.run_key("DQN-LQR", "pendulum", 0) != load_recipe("paper").run_key("DQN-LQR", "pendulum", 0)
    with pytest.raises(RecipeError, match="unknown key 'flyer.obstacl'"):
        load_recipe("paper", ["flyer.obstacl=false"])
    with pytest.raises(RecipeError, match="flyer.obstacle must be true or false"):
        load_recipe("paper", ["flyer.obstacle=maybe"])
    with pytest.raises(RecipeError, match="flyer.obstacle is not a table"):
        load_recipe("paper", ["flyer.obstacle.x=1"])


def test_a_bad_override_is_named_and_not_blamed_on_the_file():
    # The user mistyped a --set item, not the recipe file: the error says which item, after good ones.
    with pytest.raises(RecipeError) as bad:
        load_recipe("paper", ["flyer.obstacle=false", "pendulum.protocol.gama=0.9"])
    message = str(bad.value)
    assert message.startswith("override 'pendulum.protocol.gama=0.9' on ")
    assert "unknown key 'pendulum.protocol.gama'; valid keys here: " in message and " gamma," in message
    with pytest.raises(RecipeError, match=r"^override 'flyer.obstacle=maybe' on .*must be true or false"):
        load_recipe("paper", ["flyer.obstacle=maybe"])


def test_overrides_valid_only_together_are_applied_together():
    # From episodes to steps takes two items; the first alone sets both lengths, which a recipe may not.
    r = load_recipe(
        "paper", ["pendulum.protocol.learning_steps=1000", "pendulum.protocol.learning_episodes=0"]
    )
    assert (r.pendulum.protocol.learning_steps, r.pendulum.protocol.learning_episodes) == (1000, 0)
    with pytest.raises(
        RecipeError, match=r"^override 'pendulum.protocol.learning_steps=1000' on .*sets both"
    ):
        load_recipe("paper", ["pendulum.protocol.learning_steps=1000"])


def test_replace_and_task_lookup():
    r = load_recipe("paper")
    assert r.replace({"flyer.obstacle": False}).flyer.obstacle is False
    with pytest.raises(LqrreproError, match="unknown task 'acrobot'; valid: pendulum, cartpole, flyer"):
        r.task("acrobot")


def test_extends_overrides_only_the_keys_it_names(tmp_path) -> None:
    child = tmp_path / "child.toml"
    child.write_text('extends = "paper"\nname = "child"\n[pendulum.protocol]\nlearning_episodes = 7\n')
    r, paper = load_recipe(child), load_recipe("paper")
    assert r.name == "child" and r.pendulum.protocol.learning_episodes == 7
    assert r.pendulum.protocol.gamma == paper.pendulum.protocol.gamma
    assert r.flyer == paper.flyer and r.dqn == paper.dqn
    assert r.run_key("DQN", "flyer", 3) == paper.run_key("DQN", "flyer", 3)
    assert r.run_key("DQN", "pendulum", 3) != paper.run_key("DQN", "pendulum", 3)


def test_extends_cycle_and_bad_key_in_child_are_errors(tmp_path) -> None:
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text('extends = "b"\n')
    b.write_text('extends = "a"\n')
    with pytest.raises(RecipeError, match="cycle"):
        load_recipe(a)
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "paper"\n[flyer]\nobstacel = false\n')
    with pytest.raises(RecipeError, match=r"bad\.toml.*'flyer\.obstacel'"):
        load_recipe(bad)


def test_checkpoint_interval_does_not_change_the_run_key() -> None:
    paper = load_recipe("paper")
    other = load_recipe("paper", ["protocol.checkpoint_interval_s=5", "protocol.trace_every=3"])
    assert other.run_key("DDPG", "cartpole", 0) != paper.run_key("DDPG", "cartpole", 0)  # traces differ
    same = load_recipe("paper", ["protocol.checkpoint_interval_s=5"])
    assert same.run_key("DDPG", "cartpole", 0) == paper.run_key("DDPG", "cartpole", 0)
