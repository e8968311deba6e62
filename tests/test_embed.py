"""The LQR embeddings piece by piece: sMDP capture transitions, the update mask, the abstract-action encoding,
the integrated-action target, the learned-dynamics LQR, epsilon over the LQR option, and the variant rows."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch
from learner_helpers import learner_snapshot
from typer.testing import CliRunner

from lqrrepro.cli import app
from lqrrepro.control.llr import state_change
from lqrrepro.control.lqr import known_model_lqr, lqr_action
from lqrrepro.envs import make_task
from lqrrepro.errors import LqrreproError
from lqrrepro.learn import build, dqn, embed
from lqrrepro.learn.algorithm import new_cohort_state
from lqrrepro.learn.nets import init_q_net, q_values
from lqrrepro.learn.replay import Replay
from lqrrepro.learn.variants import VARIANTS, parse_variant, variant_from_parts
from lqrrepro.recipe import load_recipe

torch.set_num_threads(1)

SMALL = ["network.hidden=[8,8]"]


def _setup(variant: str, env: str, seeds=(0, 1), overrides=()):
    recipe = load_recipe("paper", [*SMALL, *overrides])
    v = VARIANTS[variant]
    task = make_task(recipe, env)
    algo, hooks = build.build_algorithm(recipe, v, task, "cpu")
    state = new_cohort_state(algo, task, recipe, v.name, env, list(seeds), "cpu")
    return recipe, task, algo, hooks, state


# ---- capture: the sMDP transition (Eq. smdp) -----------------------------------------------------------


def _step(obs, nxt, action, reward, ended, choice=0):
    """StepData for S = 1 with n = 2, f = 3, m = 1."""
    f32 = torch.float32
    return embed.StepData(
        active=np.array([True]), obs=np.array([obs], dtype=float),
        feat=torch.tensor([[obs[0], obs[1], 1.0]], dtype=f32), action=np.array([[action]], dtype=float),
        choice=np.array([choice]), reward=np.array([reward], dtype=float),
        next_obs=np.array([nxt], dtype=float),
        next_feat=torch.tensor([[nxt[0], nxt[1], 1.0]], dtype=f32), ended=np.array([ended]),
    )  # fmt: skip


def _script(absorbing_end: bool):
    """A scripted episode: out, out -> enters the box, 2 LQR steps, leaves; RL enters again, LQR, the episode
    ends inside. Returns the stored rows in order and the rewards."""
    gamma = 0.9
    # obs_t, inside?   the box is "obs[0] == 1"
    xs = [(0.0, 0.1), (0.0, 0.2), (1.0, 0.3), (1.0, 0.4), (0.0, 0.5), (1.0, 0.6), (1.0, 0.7)]
    inside = [x[0] == 1.0 for x in xs]
    rewards = [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0]
    acc = embed.smdp_tensors(1, 2, 3, 1)
    stored = []
    for t in range(6):
        step = _step(xs[t], xs[t + 1], action=0.5 * t, reward=rewards[t], ended=(t == 5), choice=t)
        mask, rows = embed.smdp_step(acc, step, np.array([inside[t]]), np.array([inside[t + 1]]), gamma,
                                     absorbing_end)  # fmt: skip
        if mask[0]:
            stored.append({k: v[0].clone() for k, v in rows.items()})
    return stored, rewards, gamma, xs


def test_smdp_transition_equals_a_hand_computation():
    stored, r, gamma, xs = _script(absorbing_end=True)
    assert len(stored) == 3
    one, held, end = stored
    # t = 0: an ordinary RL transition
    assert one["n_steps"] == 1 and one["reward"] == pytest.approx(r[0]) and not one["absorbing"]
    # t = 1 enters the box; the LQR acts at t = 2, 3; the system leaves at obs_4
    assert held["obs"].tolist() == list(xs[1]) and held["action"].item() == 0.5 and held["choice"] == 1
    assert held["n_steps"] == 3
    assert held["reward"].item() == pytest.approx(r[1] + gamma * r[2] + gamma**2 * r[3], rel=1e-6)
    assert held["next_obs"].tolist() == list(xs[4]) and not held["absorbing"]
    # t = 4 enters again; the LQR acts at t = 5 and the episode ends inside: terminal absorbing
    assert end["obs"].tolist() == list(xs[4]) and end["n_steps"] == 2
    assert end["reward"].item() == pytest.approx(r[4] + gamma * r[5], rel=1e-6)
    assert end["next_obs"].tolist() == list(xs[6]) and bool(end["absorbing"])

    # the targets, from the replay memory, against the hand computation (gamma**n, no bootstrap if absorbing)
    replay = Replay.empty(1, 2, 3, 1)
    for row in stored:
        replay.add(torch.tensor([True]), {k: v.unsqueeze(0) for k, v in row.items()})
    batch = replay.gather(torch.tensor([[0, 1, 2]]))
    q_target = init_q_net(3 + 1, [8, 8], [torch.Generator().manual_seed(3)])
    cands = torch.tensor([[-1.0], [0.0], [1.0]], dtype=torch.float64)
    action_in = cands.expand(1, 3, 3, 1).to(torch.float32)
    y = dqn.td_target(q_target, batch, action_in, gamma, reward_scale=0.1)[0]
    q_next = q_values(q_target, batch.next_feat, action_in)[0].max(dim=-1).values  # (3,)
    hand = [
        0.1 * r[0] + gamma * q_next[0],
        0.1 * (r[1] + gamma * r[2] + gamma**2 * r[3]) + gamma**3 * q_next[1],
        0.1 * (r[4] + gamma * r[5]),
    ]
    np.testing.assert_allclose(y.numpy(), np.array([float(h) for h in hand]), rtol=1e-5)


def test_smdp_end_inside_bootstraps_with_the_grl_switch():
    stored, r, gamma, xs = _script(absorbing_end=False)
    end = stored[-1]
    assert end["n_steps"] == 2 and not end["absorbing"] and end["next_obs"].tolist() == list(xs[6])


def test_smdp_episode_starting_inside_stores_nothing_while_the_lqr_acts():
    acc = embed.smdp_tensors(1, 2, 3, 1)
    step = _step((1.0, 0.0), (1.0, 0.1), 0.0, -1.0, ended=False)
    mask, _ = embed.smdp_step(acc, step, np.array([True]), np.array([True]), 0.9, True)
    assert not mask[0] and not acc["pending"][0]
    step = _step((1.0, 0.1), (0.0, 0.2), 0.0, -1.0, ended=False)  # leaves the box: still nothing pending
    mask, _ = embed.smdp_step(acc, step, np.array([True]), np.array([False]), 0.9, True)
    assert not mask[0]


def test_entering_the_box_at_the_last_step_is_an_end_inside():
    acc = embed.smdp_tensors(1, 2, 3, 1)
    step = _step((0.0, 0.0), (1.0, 0.1), 0.0, -7.0, ended=True)
    mask, rows = embed.smdp_step(acc, step, np.array([False]), np.array([True]), 0.9, True)
    assert mask[0] and rows["n_steps"][0] == 1 and bool(rows["absorbing"][0]) and rows["reward"][0] == -7.0
    assert not acc["pending"][0]


# ---- capture: a seed whose LQR is in control does not learn ---------------------------------------------


@pytest.mark.parametrize("variant", ["DQN-LQR", "DDPG-LQR"])
def test_seed_under_lqr_control_is_bit_identical_after_its_cohorts_update(variant):
    recipe, task, algo, hooks, state = _setup(variant, "pendulum")
    g = np.random.default_rng(0)
    S = 2
    for _ in range(40):  # random transitions in both memories
        obs = np.column_stack([g.uniform(0, 2 * np.pi, S), g.uniform(-5, 5, S)])
        step = embed.StepData(
            active=np.ones(S, bool), obs=obs, feat=torch.as_tensor(task.features(obs), dtype=torch.float32),
            action=g.uniform(-3, 3, (S, 1)), choice=np.zeros(S, np.int64), reward=-g.uniform(0, 50, S),
            next_obs=obs, next_feat=torch.as_tensor(task.features(obs), dtype=torch.float32),
            ended=np.zeros(S, bool),
        )  # fmt: skip
        state.replay.add(torch.ones(S, dtype=torch.bool), embed.plain_rows(step))
    obs = np.array([task.goal_obs + [0.05, 1.0], task.goal_obs + [2.0, 0.0]])  # seed 0 inside the box
    mask = hooks.learn_mask(state, obs, np.ones(S, bool))
    assert mask.tolist() == [False, True]
    before = learner_snapshot(state.learner)
    index = state.replay.sample_indices(state.rngs["replay"], mask, (16,))
    algo.update(state.learner, state.replay.gather(index), torch.as_tensor(mask))
    after = learner_snapshot(state.learner)
    for key in before:
        assert torch.equal(before[key][0], after[key][0]), key
    net = "q_net/w0" if variant.startswith("DQN") else "critic/w0"
    assert not torch.equal(before[net][1], after[net][1])


def test_capture_behaviour_is_the_lqr_inside_the_box_and_draws_no_exploration():
    recipe, task, algo, hooks, state = _setup("DQN-LQR", "pendulum", overrides=["dqn.epsilon=1.0"])
    known = known_model_lqr(task)
    obs = np.array([task.goal_obs + [0.05, 1.0], task.goal_obs + [2.0, 0.0]])
    feat = torch.as_tensor(task.features(obs), dtype=torch.float32)
    explore0 = copy.deepcopy(state.rngs["explore"][0].bit_generator.state)
    action, _ = algo.act(state, obs, feat, np.ones(2, bool))
    expected = lqr_action(known.K, known.u_ff, task.goal_obs, obs[:1], task.action_low, task.action_high)
    np.testing.assert_allclose(action[0], expected[0])
    assert state.rngs["explore"][0].bit_generator.state == explore0  # the LQR's seed drew nothing
    assert action[1, 0] in task.discrete_actions[:, 0]


# ---- abstract action --------------------------------------------------------------------------------------


def test_abstract_action_input_encoding():
    task = make_task(load_recipe("paper"), "pendulum")
    table = embed.abstract_table(np.array(task.discrete_actions), neutral=0.0)
    assert table.tolist() == [[-3.0, 0.0], [0.0, 0.0], [3.0, 0.0], [0.0, 1.0]]
    encode = embed.abstract_encoder(task.action_low, task.action_high)
    assert encode(table).tolist() == [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [0.5, 1.0]]
    flyer = make_task(load_recipe("paper"), "flyer")
    ft = embed.abstract_table(np.array(flyer.discrete_actions), neutral=0.0)
    assert ft.shape == (10, 3) and ft[-1].tolist() == [0.0, 0.0, 1.0] and (ft[:-1, 2] == 0).all()

    # the Q input of the LQR option is [features(s), normalised neutral action, 1] ...
    recipe, task, algo, hooks, state = _setup("DQN-LQR-A", "pendulum")
    assert state.learner.q_net["w0"].shape[1] == task.feature_dim + 2
    # ... and the replay memory's choice k becomes that input in the update
    batch_choice = torch.tensor([[3, 0, 1]])
    assert encode(table[batch_choice]).tolist() == [[[0.5, 1.0], [0.0, 0.0], [0.5, 0.0]]]


def test_the_lqr_slot_puts_the_action_the_option_executes_in_its_q_input():
    """``embedding.abstract_action_slot = "lqr"`` (GRL's split discretizer): the LQR option's action slot is
    LQR(s) at the state where it is offered, in acting, in tests and in the target (LQR(s') with the gains
    now), and the applied action in the replayed input; the discrete options keep theirs."""
    recipe, task, algo, hooks, state = _setup(
        "DQN-LQR-A", "pendulum", overrides=["embedding.abstract_action_slot=lqr"]
    )
    known = known_model_lqr(task)
    options = algo.inner.options
    obs = np.array([task.goal_obs + [0.1, 0.5], task.goal_obs + [-2.5, 0.0]])
    u = lqr_action(known.K, known.u_ff, task.goal_obs, obs, task.action_low, task.action_high)  # (2, 1)
    cand = options.behaviour(state.learner, obs, state.rngs["explore"], np.ones(2, bool))
    assert cand.shape == (2, 4, 2)
    np.testing.assert_allclose(cand[:, 3].numpy(), np.concatenate([u, np.ones((2, 1))], axis=1))
    assert cand[:, :3].tolist() == [[[-3.0, 0.0], [0.0, 0.0], [3.0, 0.0]]] * 2
    assert abs(u[1, 0]) == 3.0 and u[0, 0] != u[1, 0]  # a saturated LQR far from the goal, another near it
    policy = algo.test_nets(state.learner, torch.arange(2))
    np.testing.assert_allclose(options.test(policy, obs).numpy(), cand.numpy())
    nxt = torch.as_tensor(obs[::-1].copy(), dtype=torch.float64).unsqueeze(1)  # (S, B=1, n)
    target = options.target(state.learner)(nxt)
    np.testing.assert_allclose(target[:, 0, 3, 0].numpy(), u[::-1, 0])
    # the replayed input: [applied action, 1] for the LQR choice, the table's row otherwise
    applied = torch.tensor([[[1.25], [0.0]]], dtype=torch.float64)
    batch = type("Batch", (), {"choice": torch.tensor([[3, 1]]), "action": applied})
    assert options.stored(batch).tolist() == [[[1.25, 1.0], [0.0, 0.0]]]
    # the default slot keeps the neutral constant everywhere
    _, _, plain, _, pstate = _setup("DQN-LQR-A", "pendulum")
    pc = plain.inner.options.behaviour(pstate.learner, obs, pstate.rngs["explore"], np.ones(2, bool))
    assert pc[:, 3].tolist() == [[0.0, 1.0], [0.0, 1.0]]
    assert load_recipe("paper", SMALL).run_key("DQN-LQR-A", "pendulum", 0) != recipe.run_key(
        "DQN-LQR-A", "pendulum", 0
    )


@pytest.mark.parametrize("variant", ["DQN-LQR-A", "DQN-LQR-IA"])
def test_epsilon_picks_among_all_options_including_the_lqr_one(variant):
    recipe, task, algo, hooks, state = _setup(variant, "pendulum", seeds=(0,), overrides=["dqn.epsilon=1.0"])
    known = known_model_lqr(task)
    g = np.random.default_rng(1)
    counts = np.zeros(4, dtype=int)
    for _ in range(400):
        obs = (task.goal_obs + g.uniform(-0.3, 0.3, 2))[None, :]
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32)
        action, choice = algo.act(state, obs, feat, np.ones(1, bool))
        counts[choice[0]] += 1
        if choice[0] == 3:  # the LQR option applies LQR(s)
            u = lqr_action(known.K, known.u_ff, task.goal_obs, obs, task.action_low, task.action_high)
            np.testing.assert_allclose(action, u)
        else:
            assert action[0, 0] == task.discrete_actions[choice[0], 0]
    assert (counts > 60).all(), counts  # uniform over the 4 options: about 100 each


def test_ddpg_integrated_epsilon_chooses_mu_or_lqr_then_adds_noise():
    recipe, task, algo, hooks, state = _setup(
        "DDPG-LQR-IA",
        "pendulum",
        seeds=(0,),
        overrides=["ddpg.epsilon=1.0", "pendulum.protocol.ou_sigma=[0.0]"],
    )
    known = known_model_lqr(task)
    picks = []
    for t in range(200):
        obs = (task.goal_obs + [0.05 * np.sin(t), 0.1])[None, :]
        feat = torch.as_tensor(task.features(obs), dtype=torch.float32)
        action, choice = algo.act(state, obs, feat, np.ones(1, bool))
        picks.append(choice[0])
        if choice[0] == 1:  # sigma 0: exactly LQR(s)
            u = lqr_action(known.K, known.u_ff, task.goal_obs, obs, task.action_low, task.action_high)
            np.testing.assert_allclose(action, u)
    assert 60 < sum(picks) < 140


# ---- integrated action: the target uses the current gains ---------------------------------------------


def _peaked_q(params, feature_dim, c):
    """Make a Q net compute -|a_in - c| (its maximum is at the normalised action c), for every seed."""
    with torch.no_grad():
        for t in params.values():
            t.zero_()
        a = feature_dim  # the action input's row
        params["w0"][:, a, 0], params["b0"][:, 0, 0] = 1.0, -c  # relu(a_in - c)
        params["w0"][:, a, 1], params["b0"][:, 0, 1] = -1.0, c  # relu(c - a_in)
        params["w1"][:, 0, 0] = params["w1"][:, 1, 0] = 1.0  # |a_in - c|
        params["w2"][:, 0, 0] = -1.0


def test_changing_the_gains_changes_the_ia_target_of_old_transitions_without_touching_memory():
    recipe, task, algo, hooks, state = _setup("DQN-LQR-IA", "pendulum")
    g = np.random.default_rng(2)
    S = 2
    peak = task.goal_obs + np.array([0.1, 0.0])  # every next state is (about) here
    known = known_model_lqr(task)
    u_peak = lqr_action(known.K, known.u_ff, task.goal_obs, peak[None], task.action_low, task.action_high)
    _peaked_q(state.learner.q_target, task.feature_dim, c=float((u_peak[0, 0] + 3.0) / 6.0))
    for _ in range(20):
        obs = task.goal_obs + g.uniform(-0.3, 0.3, (S, 2))
        nxt = peak + g.uniform(-1e-3, 1e-3, (S, 2))
        step = embed.StepData(
            active=np.ones(S, bool), obs=obs, feat=torch.as_tensor(task.features(obs), dtype=torch.float32),
            action=g.uniform(-3, 3, (S, 1)), choice=np.zeros(S, np.int64), reward=-g.uniform(0, 5, S),
            next_obs=nxt, next_feat=torch.as_tensor(task.features(nxt), dtype=torch.float32),
            ended=np.zeros(S, bool),
        )  # fmt: skip
        state.replay.add(torch.ones(S, dtype=torch.bool), embed.plain_rows(step))
    memory = {k: v.clone() for k, v in state.replay.data.items()}
    batch = state.replay.gather(torch.arange(20).expand(S, 20))
    lqr = embed.lqr_view(state.learner)
    space = embed.lqr_space(task)
    discrete = torch.as_tensor(np.array(task.discrete_actions))
    encode = dqn.unsigned_encoder(task.action_low, task.action_high)

    def target():
        cands = embed.integrated_candidates(lqr, batch.next_obs, space, discrete)  # (S, B, 4, 1)
        return dqn.td_target(state.learner.q_target, batch, encode(cands), 0.99, 0.1), cands

    y1, c1 = target()
    q1 = q_values(state.learner.q_target, batch.next_feat, encode(c1))  # (S, B, 4)
    assert (q1.argmax(dim=-1) == 3).all()  # the LQR option is the max: the target depends on the gains
    np.testing.assert_allclose(
        c1[0, :, 3].numpy(),
        lqr_action(
            lqr.K[0].numpy(),
            lqr.u_ff[0].numpy(),
            task.goal_obs,
            batch.next_obs[0].numpy(),
            task.action_low,
            task.action_high,
        ),  # fmt: skip
    )
    learner_copy = copy.deepcopy(state.learner)
    loss1 = algo.update(learner_copy, batch, torch.ones(S, dtype=torch.bool))
    lqr.K.mul_(0.3)  # a different LQR, as after a re-solve
    y2, c2 = target()
    assert not torch.equal(c1[..., 3, :], c2[..., 3, :])
    assert not torch.equal(y1, y2)
    learner_copy = copy.deepcopy(state.learner)
    loss2 = algo.update(learner_copy, batch, torch.ones(S, dtype=torch.bool))
    assert not torch.equal(loss1, loss2)  # the engine's update reads the current gains too
    for k, v in memory.items():
        assert torch.equal(state.replay.data[k], v), k


def test_unsolved_lqr_has_no_option_in_the_ia_target():
    task = make_task(load_recipe("paper"), "pendulum")
    lqr = embed.LqrState(**embed.lqr_tensors(1, 2, 1, None))
    nxt = torch.as_tensor(task.goal_obs + np.array([[[0.1, 0.0], [0.2, 0.3]]]))
    discrete = torch.as_tensor(np.array(task.discrete_actions))
    c = embed.integrated_candidates(lqr, nxt, embed.lqr_space(task), discrete)
    assert c[0, :, 3, 0].tolist() == [discrete[0, 0].item()] * 2


# ---- learned dynamics ------------------------------------------------------------------------------------


def test_unsolved_lqr_action_is_uniform_random_and_draws_only_where_asked():
    task = make_task(load_recipe("paper"), "flyer")
    lqr = embed.LqrState(**embed.lqr_tensors(2, 6, 2, None))
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    state1 = copy.deepcopy(rngs[1].bit_generator.state)
    obs = torch.zeros((2, 500, 6), dtype=torch.float64)
    u = embed.lqr_actions(lqr, obs, embed.lqr_space(task), rngs, np.array([True, False]))
    assert u.shape == (2, 500, 2)
    assert (u[0].abs() <= 0.1).all() and u[0].std() > 0.05 and u[0].min() < -0.09 and u[0].max() > 0.09
    assert rngs[1].bit_generator.state == state1


def _pendulum_transitions(task, N, rng):
    """N transitions spread widely around the upright goal (|angle error| <= 1.5, |omega| <= 6), actions over
    the whole range: the fewer there are, the farther (and the more nonlinear) the 64 nearest neighbours."""
    obs = task.goal_obs + np.array([1.5, 6.0]) * rng.uniform(-1, 1, (N, 2))
    act = rng.uniform(-3, 3, (N, 1))
    return obs, act, task.obs_step(obs, act)


def test_learned_gain_on_the_pendulum_approaches_the_known_gain():
    recipe = load_recipe("paper")
    task = make_task(recipe, "pendulum")
    known = known_model_lqr(task)
    lqr = embed.LqrState(**embed.lqr_tensors(1, 2, 1, None))
    llr = embed.llr_tensors(1, 2, 1, recipe.learned_dynamics.memory)
    rng = np.random.default_rng(4)
    wrapping = task.obs_wrapping
    distances = []
    seen = 0
    for target in (100, 1000, 10_000):
        obs, act, nxt = _pendulum_transitions(task, target - seen, rng)
        for i in range(len(obs)):
            embed.llr_add(llr, np.array([True]), obs[i : i + 1], act[i : i + 1], nxt[i : i + 1], wrapping)
        seen = target
        res = embed.refit_lqr(lqr, llr, np.array([0]), task, recipe.learned_dynamics, known)
        assert res[0].ok
        distances.append(res[0].gain_distance)
    # measured: 1.26, 0.79, 0.27 against |K_known| = 7.31
    assert distances[0] > distances[1] > distances[2]
    assert distances[0] > 0.1 * np.linalg.norm(known.K) > 0.05 * np.linalg.norm(known.K) > distances[2]
    np.testing.assert_allclose(lqr.K[0].numpy(), known.K, atol=0.05 * np.linalg.norm(known.K))
    assert bool(lqr.solved[0]) and int(lqr.attempts[0]) == 3 and int(lqr.failures[0]) == 0


def test_llr_memory_keeps_the_most_recent_transitions():
    llr = embed.llr_tensors(2, 2, 1, capacity=3)
    wrapping = np.array([2 * np.pi, 0.0])
    for t in range(5):
        obs = np.array([[0.0, float(t)], [0.0, 10.0 + t]])
        embed.llr_add(llr, np.array([True, t % 2 == 0]), obs, np.zeros((2, 1)), obs + 0.5, wrapping)
    assert llr["count"].tolist() == [3, 3] and llr["total"].tolist() == [5, 3]
    assert sorted(llr["inputs"][0, :, 1].tolist()) == [2.0, 3.0, 4.0]
    assert sorted(llr["inputs"][1, :, 1].tolist()) == [10.0, 12.0, 14.0]
    np.testing.assert_allclose(llr["targets"][0].numpy(), state_change(np.zeros((3, 2)), np.full((3, 2), 0.5),
                                                                       wrapping))  # fmt: skip


def test_relevance_memory_drops_near_copies_and_keeps_the_most_relevant():
    """GRL's sample store: a transition within sqrt(min_relevance) of a stored one is not added; a full memory
    evicts its least relevant sample for a more relevant one and drops a less relevant one."""
    wrapping = np.array([2 * np.pi, 0.0])
    llr = embed.llr_tensors(1, 2, 1, capacity=3, rule="relevance")

    def offer(x: float) -> None:
        obs = np.array([[0.0, x]])
        embed.llr_add(llr, np.array([True]), obs, np.zeros((1, 1)), obs + 0.5, wrapping, min_relevance=1e-6)

    offer(0.0)  # the first sample's relevance is 1
    offer(0.0005)  # squared distance 2.5e-7 <= 1e-6: a near-copy, dropped
    offer(2.0)  # relevance 4
    offer(2.5)  # relevance 0.25: the memory is full now
    assert llr["count"].tolist() == [3] and llr["total"].tolist() == [4]
    assert sorted(llr["inputs"][0, :, 1].tolist()) == [0.0, 2.0, 2.5]
    offer(2.6)  # relevance 0.01, less than every stored one: dropped
    assert sorted(llr["inputs"][0, :, 1].tolist()) == [0.0, 2.0, 2.5]
    offer(-3.0)  # relevance 9 replaces the least relevant (2.5, relevance 0.25)
    assert sorted(llr["inputs"][0, :, 1].tolist()) == [-3.0, 0.0, 2.0]
    assert sorted(llr["relevance"][0].tolist()) == [1.0, 4.0, 9.0]
    assert llr["count"].tolist() == [3] and llr["total"].tolist() == [6]


def test_a_full_relevance_memory_evicts_per_seed_as_each_seed_alone_would():
    """The eviction path under a cohort: each seed's memory, filled far past its capacity with drops and
    evictions, is bit for bit the memory that seed builds alone from its own offered transitions (the
    pinned returns never fill a memory, so they do not guard this path)."""
    rng = np.random.default_rng(11)
    S, n, m, capacity, steps = 3, 4, 1, 16, 400
    wrapping = np.array([0.0, 2 * np.pi, 0.0, 0.0])
    cohort = embed.llr_tensors(S, n, m, capacity, rule="relevance")
    alone = [embed.llr_tensors(1, n, m, capacity, rule="relevance") for _ in range(S)]
    first_full: dict[int, torch.Tensor] = {}
    for _ in range(steps):
        obs = rng.standard_normal((S, n)) * rng.choice([1e-4, 1.0], size=(S, 1))  # near-copies, spread
        action, next_obs = rng.uniform(-1, 1, (S, m)), obs + 0.1 * rng.standard_normal((S, n))
        mask = rng.random(S) < 0.7
        embed.llr_add(cohort, mask, obs, action, next_obs, wrapping, min_relevance=1e-6)
        for s in np.flatnonzero(mask):
            embed.llr_add(alone[s], np.array([True]), obs[s : s + 1], action[s : s + 1], next_obs[s : s + 1],
                          wrapping, min_relevance=1e-6)  # fmt: skip
        for s in range(S):
            if int(cohort["count"][s]) == capacity and s not in first_full:
                first_full[s] = cohort["inputs"][s].clone()
    for s in range(S):
        assert int(cohort["count"][s]) == capacity and int(cohort["total"][s]) > 2 * capacity
        for key in ("inputs", "targets", "relevance", "count", "total"):
            assert torch.equal(cohort[key][s], alone[s][key][0]), (s, key)
        replaced = (cohort["inputs"][s] != first_full[s]).any(dim=1)
        assert 0 < int(replaced.sum()) < capacity  # some samples evicted since it filled, not all


def test_a_memory_held_at_the_goal_keeps_its_spread_under_the_relevance_rule():
    """The failure the rule prevents: transitions at a goal the LQR holds flood a ring buffer and push out
    the spread ones the LLR fit needs (the fit then sees near-copies of one state, whose slope the ridge
    decides); GRL's store drops the near-copies and keeps the spread."""
    recipe = load_recipe("paper")
    task = make_task(recipe, "pendulum")
    rng = np.random.default_rng(5)
    wide = _pendulum_transitions(task, 200, rng)
    held_obs = task.goal_obs + 1e-5 * rng.standard_normal((1000, 2))
    held_act = 1e-4 * rng.standard_normal((1000, 1))
    held = held_obs, held_act, task.obs_step(held_obs, held_act)
    spread = {}
    for rule in ("recent", "relevance"):
        llr = embed.llr_tensors(1, 2, 1, 300, rule)
        for obs, act, nxt in (wide, held):
            for i in range(len(obs)):
                embed.llr_add(llr, np.array([True]), obs[i : i + 1], act[i : i + 1], nxt[i : i + 1],
                              task.obs_wrapping)  # fmt: skip
        kept = llr["inputs"][0, : int(llr["count"][0]), :2].numpy()
        spread[rule] = (len(kept), float(np.abs(kept - task.goal_obs).max(axis=0)[0]))
    assert spread["recent"][0] == 300 and spread["recent"][1] < 1e-3  # only the held goal is left
    # the 200 spread transitions and the first of the held ones (its near-copies are dropped)
    assert spread["relevance"][0] == 201 and spread["relevance"][1] > 1.0


@pytest.mark.parametrize("zero_gain_random", [True, False])
def test_a_zero_gain_leaves_the_lqr_action_random(zero_gain_random):
    """Every neighbour of the goal query took the query's action (DQN's 0 among its discrete actions), so B
    and the solved gain are zero. GRL's state_feedback reads all-zero gains as no gain and acts at random;
    applying the zero gain instead holds u = u_ff, and the memory never sees another action near the goal."""
    recipe = load_recipe("paper", [f"learned_dynamics.zero_gain_random={str(zero_gain_random).lower()}"])
    task = make_task(recipe, "pendulum")
    known = known_model_lqr(task)
    lqr = embed.LqrState(**embed.lqr_tensors(1, 2, 1, None))
    llr = embed.llr_tensors(1, 2, 1, 1000, "relevance")
    rng = np.random.default_rng(2)
    obs = task.goal_obs + np.array([0.3, 2.0]) * rng.uniform(-1, 1, (200, 2))
    act = np.zeros((200, 1))
    for i in range(200):
        embed.llr_add(llr, np.array([True]), obs[i : i + 1], act[i : i + 1], task.obs_step(obs[i : i + 1],
                      act[i : i + 1]), task.obs_wrapping)  # fmt: skip
    res = embed.refit_lqr(lqr, llr, np.array([0]), task, recipe.learned_dynamics, known)
    assert res[0].ok and np.all(res[0].K == 0)  # the solve succeeded, with a zero gain
    assert bool(lqr.solved[0]) is not zero_gain_random
    u = embed.lqr_actions(lqr, torch.as_tensor(obs[None]), embed.lqr_space(task), [np.random.default_rng(0)],
                          np.array([True]))  # fmt: skip
    if zero_gain_random:
        assert u.std() > 1.0 and u.min() >= -3 and u.max() <= 3  # uniform over [-3, 3]
    else:
        assert (u == 0).all()


def test_failed_refit_keeps_the_previous_gains_and_is_counted():
    recipe = load_recipe("paper")
    task = make_task(recipe, "pendulum")
    known = known_model_lqr(task)
    lqr = embed.LqrState(**embed.lqr_tensors(2, 2, 1, known))  # seed 0 starts from the known gains
    lqr.solved[1] = False
    lqr.K[1] = 0.0
    llr = embed.llr_tensors(2, 2, 1, 100)
    wrapping = task.obs_wrapping
    obs = np.tile(task.goal_obs, (2, 1))
    embed.llr_add(llr, np.array([True, True]), obs, np.zeros((2, 1)), np.full((2, 2), np.nan), wrapping)
    res = embed.refit_lqr(lqr, llr, np.array([0, 1]), task, recipe.learned_dynamics, known)
    assert not res[0].ok and not res[1].ok and np.isnan(res[0].gain_distance)
    np.testing.assert_array_equal(lqr.K[0].numpy(), known.K)
    assert lqr.failures.tolist() == [1, 1] and lqr.solved.tolist() == [True, False]
    # an empty memory is not an attempt
    empty = embed.llr_tensors(1, 2, 1, 100)
    lqr1 = embed.LqrState(**embed.lqr_tensors(1, 2, 1, None))
    assert embed.refit_lqr(lqr1, empty, np.array([0]), task, recipe.learned_dynamics, known) == {}
    assert int(lqr1.attempts[0]) == 0


def test_learned_dynamics_episode_start_refits_and_records_the_gain_distance():
    recipe, task, algo, hooks, state = _setup("DQN-LQR-IA-LD", "pendulum", seeds=(0,))
    assert not bool(state.learner.lqr["solved"][0])
    rng = np.random.default_rng(5)
    obs, act, nxt = _pendulum_transitions(task, 500, rng)
    wrapping = task.obs_wrapping
    for i in range(len(obs)):
        embed.llr_add(
            state.learner.llr, np.array([True]), obs[i : i + 1], act[i : i + 1], nxt[i : i + 1], wrapping
        )
    hooks.on_episode_start(state, np.array([True]))
    diag = state.diagnostics[0]
    assert bool(state.learner.lqr["solved"][0]) and len(diag["gain_distance"]) == 1
    assert diag["gain_distance"][0] < 0.2 * np.linalg.norm(known_model_lqr(task).K)


def test_known_dynamics_solve_once_from_the_model():
    recipe, task, algo, hooks, state = _setup("DDPG-LQR-IA", "flyer")
    known = known_model_lqr(task)
    for s in range(2):
        np.testing.assert_array_equal(state.learner.lqr["K"][s].numpy(), known.K)
        np.testing.assert_array_equal(state.learner.lqr["u_ff"][s].numpy(), known.u_ff)
    assert state.learner.llr == {} and state.learner.lqr["solved"].all()
    K0 = state.learner.lqr["K"].clone()
    hooks.on_episode_start(state, np.array([True, True]))
    assert torch.equal(K0, state.learner.lqr["K"])


# ---- the variant rows -----------------------------------------------------------------------------------


def test_the_twelve_variants_are_data():
    assert list(VARIANTS) == [
        "DQN", "DQN-LQR", "DQN-LQR-A", "DQN-LQR-IA", "DQN-LQR-LD", "DQN-LQR-A-LD", "DQN-LQR-IA-LD",
        "DDPG", "DDPG-LQR", "DDPG-LQR-IA", "DDPG-LQR-LD", "DDPG-LQR-IA-LD",
    ]  # fmt: skip
    v = VARIANTS["DQN-LQR-A-LD"]
    assert (v.algorithm, v.embedding, v.learned_dynamics) == ("dqn", "abstract", True)
    assert VARIANTS["DDPG-LQR"].embedding == "capture" and not VARIANTS["DDPG-LQR"].learned_dynamics
    for name in ("DDPG-LQR-A", "ddpg-lqr-a-ld"):
        with pytest.raises(LqrreproError, match="DDPG cannot use the abstract LQR action"):
            parse_variant(name)
    with pytest.raises(LqrreproError, match="DDPG cannot use the abstract"):
        variant_from_parts("ddpg", "abstract", False)
    with pytest.raises(LqrreproError, match="unknown variant 'DQN-LQR-X'; valid: DQN, DQN-LQR"):
        parse_variant("DQN-LQR-X")


def test_variants_command_lists_what_each_combines():
    result = CliRunner().invoke(app, ["variants"])
    assert result.exit_code == 0
    lines = result.output.splitlines()
    row = next(line for line in lines if line.startswith("DQN-LQR-IA-LD "))
    assert "integrated" in row and "learned" in row
    assert sum(1 for line in lines if line.split(" ")[0] in VARIANTS) == 12
    assert lines[-1].startswith("not defined: DDPG-LQR-A")  # says why it is not there


def test_variants_json_is_one_object_per_variant_in_table_order():
    result = CliRunner().invoke(app, ["variants", "--json"])
    assert result.exit_code == 0
    rows = [json.loads(line) for line in result.output.splitlines()]
    assert [r["name"] for r in rows] == list(VARIANTS)
    assert all(set(r) == {"name", "algorithm", "embedding", "dynamics", "description"} for r in rows)
    by_name = {r["name"]: r for r in rows}
    assert by_name["DQN"]["embedding"] == "none" and by_name["DQN"]["dynamics"] is None  # no LQR, no model
    assert by_name["DDPG-LQR-IA"]["dynamics"] == "known"
    assert (by_name["DQN-LQR-A-LD"]["algorithm"], by_name["DQN-LQR-A-LD"]["embedding"]) == ("dqn", "abstract")
    assert by_name["DQN-LQR-A-LD"]["dynamics"] == "learned"


def test_run_command_accepts_every_variant_and_refuses_ddpg_abstract(tmp_path):
    runner = CliRunner()
    result = runner.invoke(app, ["run", "DDPG-LQR-A", "pendulum", "--seeds", "0"])
    assert result.exit_code == 2
    assert result.output.startswith("Error: DDPG cannot use the abstract LQR action (-LQR-A)")
    out = tmp_path / "r.jsonl"
    args = ["--seeds", "0", "--episodes", "1", "--quiet", "--out", str(out), "--set", "network.hidden=[8,8]",
            "--set", "pendulum.steps_per_episode=10"]  # fmt: skip
    result = runner.invoke(app, ["run", "dqn-lqr-ia-ld", "pendulum", *args])
    assert result.exit_code == 0, result.output
    assert out.read_text().count("\n") == 1


# ---- test episodes: an unsolved seed's random LQR action is its own (issue 20) --------------------------


def _test_policy(variant: str, env: str):
    recipe, task, algo, hooks, state = _setup(variant, env)
    policy = algo.test_nets(state.learner, torch.arange(2))
    assert not policy.lqr["solved"].any()  # -LD, before its first refit: LQR(s) is a random action
    return task, algo, policy


def _states(policy) -> list:
    return [copy.deepcopy(g.bit_generator.state) for g in policy.rngs]


@pytest.mark.parametrize("variant", ["DQN-LQR-LD", "DDPG-LQR-LD"])
def test_a_captured_seed_draws_its_test_action_without_moving_the_generator_of_a_seed_outside(variant):
    # Before the fix a test step with any seed in the box drew for every seed of the cohort, so a seed's
    # later test actions depended on when its cohort-mates were captured (the cart-pole's DQN-LQR-LD seed 0
    # scored -1452.98 in its first test alone and -1477.78 in its cohort of 3).
    task, algo, policy = _test_policy(variant, "pendulum")
    obs = np.array([task.goal_obs + [2.5, 0.0], task.goal_obs])  # seed 0 outside the box, seed 1 inside
    assert list(task.in_capture(obs)) == [False, True]
    before = _states(policy)
    algo.greedy(policy, obs, torch.as_tensor(task.features(obs), dtype=torch.float32))
    after = _states(policy)
    assert after[0] == before[0]  # seed 0's LQR did not act: its test generator did not move
    assert after[1] != before[1]  # seed 1's did, with a random action


def test_choosing_the_lqr_option_in_a_test_draws_only_for_the_seeds_that_chose_it():
    task, algo, policy = _test_policy("DQN-LQR-A-LD", "cartpole")
    obs = np.repeat(task.goal_obs[None], 2, axis=0)
    options = algo.inner.options  # the DQN inside the wrapper that keeps the LQR state
    cand = options.test(policy, obs)
    k = len(task.discrete_actions)
    before = _states(policy)
    choice = np.array([0, k])  # seed 0 a discrete action, seed 1 the LQR option
    applied = options.test_applied(policy, cand, choice, obs)
    after = _states(policy)
    assert after[0] == before[0] and after[1] != before[1]
    np.testing.assert_array_equal(applied[0], task.discrete_actions[0])
