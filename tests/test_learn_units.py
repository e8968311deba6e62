"""Fidelity tests of the learning engine's pieces against per-seed references written from the equations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from learner_helpers import learner_snapshot

from lqrrepro.learn import ddpg, dqn, value
from lqrrepro.learn.nets import glorot_uniform, init_critic, init_q_net
from lqrrepro.learn.optim import adam_init, adam_step, adam_step_reference
from lqrrepro.learn.replay import Replay, Transitions

torch.set_num_threads(1)
torch.set_flush_denormal(True)


def gens(seeds):
    return [torch.Generator().manual_seed(s) for s in seeds]


def random_batch(
    S: int, B: int, n: int, f: int, m: int, seed: int = 0, absorbing_every: int = 0
) -> Transitions:
    g = torch.Generator().manual_seed(seed)
    absorbing = torch.zeros(S, B, dtype=torch.bool)
    if absorbing_every:
        absorbing[:, ::absorbing_every] = True
    return Transitions(
        obs=torch.randn(S, B, n, generator=g, dtype=torch.float64),
        feat=torch.rand(S, B, f, generator=g),
        action=(torch.rand(S, B, m, generator=g, dtype=torch.float64) * 6 - 3),
        choice=torch.zeros(S, B, dtype=torch.int64),
        reward=-torch.rand(S, B, generator=g) * 50,
        n_steps=torch.randint(1, 4, (S, B), generator=g),
        next_obs=torch.randn(S, B, n, generator=g, dtype=torch.float64),
        next_feat=torch.rand(S, B, f, generator=g),
        absorbing=absorbing,
    )


def seed_params(params, s):
    return {k: v[s] for k, v in params.items()}


def plain_mlp(p, x, out="linear"):
    """One seed's MLP, unbatched: x (B, in)."""
    n = len(p) // 2
    for i in range(n):
        x = x @ p[f"w{i}"] + p[f"b{i}"][0]
        if i < n - 1:
            x = torch.relu(x)
    return torch.tanh(x) if out == "tanh" else x


def plain_critic(p, feat, a):
    h = torch.relu(feat @ p["w0"] + p["b0"][0])
    h = torch.relu(torch.cat([h, a], -1) @ p["w1"] + p["b1"][0])
    return (h @ p["w2"] + p["b2"][0]).squeeze(-1)


# ---- networks ---------------------------------------------------------------------------------


def test_glorot_bounds_and_zero_biases():
    w = glorot_uniform(400, 300, gens([0, 1]))
    limit = math.sqrt(6 / 700)
    assert w.shape == (2, 400, 300)
    assert float(w.abs().max()) <= limit
    assert float(w.abs().max()) > 0.99 * limit  # fills the interval
    assert abs(float(w.mean())) < 0.01 * limit
    assert abs(float(w.var()) - limit**2 / 3) < 0.02 * limit**2  # U(-l, l) variance l^2 / 3
    assert not torch.equal(w[0], w[1])
    c = init_critic(3, 1, [400, 300], gens([0]))
    assert c["w1"].shape == (1, 401, 300)  # the action enters at layer 2
    assert float(c["w1"].abs().max()) <= math.sqrt(6 / 701)
    assert all(float(c[f"b{i}"].abs().max()) == 0.0 for i in range(3))


def test_init_of_a_seed_does_not_depend_on_its_cohort():
    alone = init_q_net(4, [400, 300], gens([7]))
    together = init_q_net(4, [400, 300], gens([3, 7, 9]))
    for k in alone:
        assert torch.equal(alone[k][0], together[k][1])


# ---- Adam ---------------------------------------------------------------------------------------


def test_adam_matches_tf1_equations_and_masked_seed_is_bit_identical():
    S = 3
    params = init_q_net(4, [8, 6], gens(range(S)))
    ref = {k: v.clone() for k, v in params.items()}
    state, ref_state = adam_init(params), adam_init(ref)
    # hand-written TF1 Adam for seed 0, float64
    hand = {k: v[0].double().clone() for k, v in params.items()}
    hm = {k: torch.zeros_like(v) for k, v in hand.items()}
    hv = {k: torch.zeros_like(v) for k, v in hand.items()}
    g = torch.Generator().manual_seed(5)
    mask = torch.tensor([True, False, True])
    frozen = {k: v[1].clone() for k, v in params.items()}
    for t in range(1, 6):
        grads = {k: torch.randn(v.shape, generator=g) * 10.0 ** -(t % 3) for k, v in params.items()}
        adam_step(params, grads, state, mask, 1e-3)
        adam_step_reference(ref, grads, ref_state, mask, 1e-3)
        lr_t = 1e-3 * math.sqrt(1 - 0.999**t) / (1 - 0.9**t)
        for k in hand:
            gk = grads[k][0].double()
            hm[k] = 0.9 * hm[k] + 0.1 * gk
            hv[k] = 0.999 * hv[k] + 0.001 * gk * gk
            hand[k] = hand[k] - lr_t * hm[k] / (hv[k].sqrt() + 1e-8)
    for k in params:
        torch.testing.assert_close(params[k][0].double(), hand[k], rtol=1e-5, atol=1e-7)
        torch.testing.assert_close(params[k], ref[k], rtol=1e-5, atol=1e-7)
        assert torch.equal(params[k][1], frozen[k])
        assert torch.equal(state.m[k][1], torch.zeros_like(state.m[k][1]))
        assert torch.equal(state.v[k][1], torch.zeros_like(state.v[k][1]))
    assert state.step.tolist() == [5, 0, 5]


# ---- DQN ------------------------------------------------------------------------------------------


ACTIONS = np.array([[-3.0], [0.0], [3.0]])


def test_dqn_target_and_loss_equal_per_seed_reference():
    S, B = 3, 16
    q_net = init_q_net(4, [32, 16], gens([1, 2, 3]))
    q_target = init_q_net(4, [32, 16], gens([4, 5, 6]))
    batch = random_batch(S, B, 2, 3, 1, absorbing_every=5)
    cand = dqn.discrete_candidates(ACTIONS)
    enc = dqn.unsigned_encoder([-3.0], [3.0])
    y = dqn.td_target(q_target, batch, enc(cand(batch.next_obs)), gamma=0.99, reward_scale=0.1)
    loss = dqn.q_loss(q_net, batch, enc(batch.action), y)
    for s in range(S):
        pt, p = seed_params(q_target, s), seed_params(q_net, s)
        for b in range(B):
            qs = [
                plain_mlp(
                    pt,
                    torch.cat([batch.next_feat[s, b], torch.tensor([(a + 3) / 6], dtype=torch.float32)])[
                        None
                    ],
                )
                for a in (-3.0, 0.0, 3.0)
            ]
            best = max(float(q) for q in qs)
            ref = 0.1 * float(batch.reward[s, b])
            if not batch.absorbing[s, b]:
                ref += 0.99 ** int(batch.n_steps[s, b]) * best
            assert float(y[s, b]) == pytest.approx(ref, rel=1e-5, abs=1e-5)
        x = torch.cat([batch.feat[s], ((batch.action[s] + 3) / 6).float()], -1)
        ref_loss = float(((plain_mlp(p, x).squeeze(-1) - y[s]) ** 2).mean())
        assert float(loss[s]) == pytest.approx(ref_loss, rel=1e-5)


def _dqn_update(learner, batch, mask, interval=1000):
    return dqn.dqn_update(
        learner, batch, mask, candidates=dqn.discrete_candidates(ACTIONS),
        encode=dqn.unsigned_encoder([-3.0], [3.0]), gamma=0.99, reward_scale=0.1, learning_rate=1e-3,
        target_interval=interval,
    )  # fmt: skip


def _snapshot(learner):
    return learner_snapshot(learner)


def test_dqn_masked_seed_bit_identical_and_others_change():
    learner = dqn.dqn_init(4, [400, 300], gens([0, 1, 2]), "cpu")
    before = _snapshot(learner)
    _dqn_update(learner, random_batch(3, 16, 2, 3, 1), torch.tensor([True, False, True]), interval=1)
    after = _snapshot(learner)
    for k in before:
        assert torch.equal(before[k][1], after[k][1]), k
    assert not torch.equal(before["q_net/w0"][0], after["q_net/w0"][0])
    assert torch.equal(after["q_target/w2"][0], after["q_net/w2"][0])  # interval 1: copied
    assert after["updates"].tolist() == [1, 0, 1]


def test_dqn_hard_copy_fires_exactly_every_interval_updates_of_that_seed():
    learner = dqn.dqn_init(4, [8, 8], gens([0, 1]), "cpu")
    copies = {0: [], 1: []}
    for u in range(1, 13):
        mask = torch.tensor([True, u % 2 == 0])  # seed 1 updates every other call
        prev = {k: v.clone() for k, v in learner.q_target.items()}
        _dqn_update(learner, random_batch(2, 16, 2, 3, 1, seed=u), mask, interval=3)
        for s in (0, 1):
            if not torch.equal(prev["w0"][s], learner.q_target["w0"][s]):
                copies[s].append(u)
                assert torch.equal(learner.q_target["w0"][s], learner.q_net["w0"][s])
    assert copies[0] == [3, 6, 9, 12]
    assert copies[1] == [6, 12]  # its 3rd and 6th update


# ---- DDPG ------------------------------------------------------------------------------------------


def _ddpg_kwargs(interval=50):
    return dict(
        encode=ddpg.signed_encoder([3.0]), gamma=0.99, reward_scale=0.1, critic_lr=1e-3, actor_lr=1e-4,
        tau=0.01, target_interval=interval,
    )  # fmt: skip


def test_ddpg_target_losses_and_actor_gradient_equal_per_seed_reference():
    S, B = 2, 16
    learner = ddpg.ddpg_init(3, 1, [32, 16], gens([1, 2]), "cpu")
    # make targets differ from the online nets
    learner.actor_target = {k: v + 0.01 for k, v in learner.actor_target.items()}
    learner.critic_target = {k: v - 0.01 for k, v in learner.critic_target.items()}
    batch = random_batch(S, B, 2, 3, 1, absorbing_every=4)
    enc = ddpg.signed_encoder([3.0])
    extra = torch.zeros(S, B, 1, 1, dtype=torch.float64) + 1.5  # one extra candidate action 1.5
    y = ddpg.ddpg_target(learner.actor_target, learner.critic_target, batch, 0.99, 0.1)
    y_extra = ddpg.ddpg_target(learner.actor_target, learner.critic_target, batch, 0.99, 0.1, enc(extra))
    loss_q = ddpg.critic_loss(learner.critic, batch, enc(batch.action), y).detach()
    loss_mu = ddpg.actor_loss(learner.actor, learner.critic, batch)
    actor_grads = torch.autograd.grad(loss_mu.sum(), list(learner.actor.values()))
    for s in range(S):
        at, ct = seed_params(learner.actor_target, s), seed_params(learner.critic_target, s)
        a_next = plain_mlp(at, batch.next_feat[s], out="tanh")
        q_next = plain_critic(ct, batch.next_feat[s], a_next)
        q_lqr = plain_critic(ct, batch.next_feat[s], torch.full((B, 1), 0.5))
        disc = 0.99 ** batch.n_steps[s].float()
        live = (~batch.absorbing[s]).float()
        torch.testing.assert_close(y[s], 0.1 * batch.reward[s] + live * disc * q_next, rtol=1e-5, atol=1e-5)
        best = torch.maximum(q_next, q_lqr)
        torch.testing.assert_close(
            y_extra[s], 0.1 * batch.reward[s] + live * disc * best, rtol=1e-5, atol=1e-5
        )
        c = seed_params(learner.critic, s)
        ref_q = ((plain_critic(c, batch.feat[s], (batch.action[s] / 3).float()) - y[s]) ** 2).mean().detach()
        assert loss_q[s].item() == pytest.approx(ref_q.item(), rel=1e-5)
        # actor gradient: sum over the batch of dQ/da * da/dtheta (GRL's tf.gradients(a_out, theta, -dQ/da))
        a = {k: v[s].detach().clone().requires_grad_(True) for k, v in learner.actor.items()}
        mu = plain_mlp(a, batch.feat[s], out="tanh")
        mu_in = mu.detach().requires_grad_(True)
        dq_da = torch.autograd.grad(plain_critic(c, batch.feat[s], mu_in).sum(), mu_in)[0]  # (B, 1)
        ref_grads = torch.autograd.grad(mu, list(a.values()), grad_outputs=-dq_da)
        for g, rg in zip(actor_grads, ref_grads, strict=True):
            torch.testing.assert_close(g[s], rg, rtol=1e-4, atol=1e-6)


def test_ddpg_masked_seed_bit_identical_and_soft_update_schedule():
    learner = ddpg.ddpg_init(3, 1, [16, 8], gens([0, 1]), "cpu")
    syncs = {0: [], 1: []}
    frozen_seed = {k: v[1].clone() for k, v in learner.critic.items()}
    for u in range(1, 8):
        mask = torch.tensor([True, False])
        prev = {k: v.clone() for k, v in learner.critic_target.items()}
        prev_actor = {k: v.clone() for k, v in learner.actor_target.items()}
        online = {k: v.detach().clone() for k, v in learner.critic.items()}
        ddpg.ddpg_update(learner, random_batch(2, 16, 2, 3, 1, seed=u), mask, **_ddpg_kwargs(interval=3))
        if not torch.equal(prev["w0"][0], learner.critic_target["w0"][0]):
            syncs[0].append(u)
            # theta' <- tau theta + (1 - tau) theta', with the critic after this minibatch's step
            ref = 0.01 * learner.critic["w0"][0] + 0.99 * prev["w0"][0]
            torch.testing.assert_close(learner.critic_target["w0"][0], ref)
            assert not torch.equal(prev_actor["w0"][0], learner.actor_target["w0"][0])
        if not torch.equal(prev["w0"][1], learner.critic_target["w0"][1]):
            syncs[1].append(u)
        assert not torch.equal(online["w0"][0], learner.critic["w0"][0])
    assert syncs == {0: [3, 6], 1: []}
    for k in frozen_seed:
        assert torch.equal(learner.critic[k][1], frozen_seed[k])
    assert learner.critic_adam.step.tolist() == [7, 0]
    assert learner.actor_adam.step.tolist() == [7, 0]


# ---- behaviour ------------------------------------------------------------------------------------


def test_epsilon_greedy_picks_among_all_options_and_breaks_ties_at_random():
    rngs = [np.random.default_rng(0)]
    q = np.array([[0.0, 5.0, 1.0]])
    picks = np.array([value.epsilon_greedy(q, rngs, 0.3, np.array([True]))[0] for _ in range(6000)])
    share = np.bincount(picks, minlength=3) / len(picks)
    # greedy w.p. 0.7 + 0.3/3, each other w.p. 0.1
    assert share == pytest.approx([0.1, 0.8, 0.1], abs=0.02)
    tie = np.array([[2.0, 2.0, 1.0]])
    picks = np.array([value.epsilon_greedy(tie, rngs, 0.0, np.array([True]))[0] for _ in range(2000)])
    assert set(picks.tolist()) == {0, 1}
    inactive = np.random.default_rng(1)
    state = inactive.bit_generator.state
    value.epsilon_greedy(q, [inactive], 0.5, np.array([False]))
    assert inactive.bit_generator.state == state


def test_ou_noise_reverts_to_zero_and_inactive_seeds_draw_nothing():
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    state1 = rngs[1].bit_generator.state
    n = np.array([[10.0], [10.0]])
    n2 = ddpg.ou_step(n, rngs, 0.15, np.array([0.0]), np.array([True, False]))
    assert n2[0, 0] == pytest.approx(8.5)
    assert n2[1, 0] == 10.0 and rngs[1].bit_generator.state == state1


# ---- replay -----------------------------------------------------------------------------------------


def _rows(S, value):
    return {
        "obs": torch.full((S, 2), value, dtype=torch.float64), "feat": torch.full((S, 3), value),
        "action": torch.full((S, 1), value, dtype=torch.float64), "choice": torch.zeros(S, dtype=torch.int64),
        "reward": torch.full((S,), value), "n_steps": torch.ones(S, dtype=torch.int64),
        "next_obs": torch.full((S, 2), value, dtype=torch.float64), "next_feat": torch.full((S, 3), value),
        "absorbing": torch.zeros(S, dtype=torch.bool),
    }  # fmt: skip


def test_replay_grows_samples_own_memory_and_circular_capacity():
    mem = Replay.empty(2, 2, 3, 1)
    for i in range(1500):  # past the initial allocation of 1024
        mem.add(torch.tensor([True, i % 3 == 0]), _rows(2, float(i)))
    assert mem.count.tolist() == [1500, 500]
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    idx = mem.sample_indices(rngs, np.array([True, True]), (4, 16))
    assert idx.shape == (2, 4, 16) and int(idx[1].max()) < 500
    batch = mem.gather(idx[:, 0])
    assert torch.all(batch.reward[1] % 3 == 0)  # seed 1 only holds every third transition
    rows = torch.arange(2).unsqueeze(1)
    for name, field in batch._asdict().items():  # the linear gather is the per-seed fancy index
        expected = mem.data[name][rows, idx[:, 0]]
        assert field.dtype == expected.dtype and torch.equal(field, expected), name
    ring = Replay.empty(1, 2, 3, 1, capacity=4)
    for i in range(6):
        ring.add(torch.tensor([True]), _rows(1, float(i)))
    assert ring.count.tolist() == [4] and sorted(ring.data["reward"][0].tolist()) == [2.0, 3.0, 4.0, 5.0]
    restored = Replay.from_seed_states([mem.seed_state(1)], 2, 3, 1)
    assert torch.equal(restored.data["reward"][0, :500], mem.data["reward"][1, :500])
    assert int(restored.total[0]) == 500


def test_ddpg_grl_target_start_blends_each_targets_own_init_once():
    """GRL at paper time: target = tau * online + (1 - tau) * the target's own Glorot init (drawn after
    the online networks from the same generator); "copy" gives exact copies and the same online nets."""
    tau = 0.01
    grl = ddpg.ddpg_init(3, 1, [16, 8], gens([4, 5]), "cpu", target_init="grl", tau=tau)
    copy = ddpg.ddpg_init(3, 1, [16, 8], gens([4, 5]), "cpu", target_init="copy", tau=tau)
    # the same online networks in both modes: the target draws come after them
    for k in grl.actor:
        assert torch.equal(grl.actor[k], copy.actor[k]) and torch.equal(grl.critic[k], copy.critic[k])
        assert torch.equal(copy.actor_target[k], copy.actor[k])
    # replay the draws by hand: actor, critic, then the targets' own actor and critic
    g = gens([4, 5])
    from lqrrepro.learn.nets import init_actor

    actor = init_actor(3, 1, [16, 8], g)
    init_critic(3, 1, [16, 8], g)
    own_actor = init_actor(3, 1, [16, 8], g)
    own_critic = init_critic(3, 1, [16, 8], g)
    for k in actor:
        assert torch.equal(actor[k], grl.actor[k])
        torch.testing.assert_close(
            grl.actor_target[k], tau * grl.actor[k] + (1 - tau) * own_actor[k], rtol=0, atol=0
        )
        torch.testing.assert_close(
            grl.critic_target[k], tau * grl.critic[k] + (1 - tau) * own_critic[k], rtol=0, atol=0
        )
    # about 99 % independent: far from the online weights, unlike a copy
    assert not torch.allclose(grl.actor_target["w0"], grl.actor["w0"], atol=1e-3)
    with pytest.raises(ValueError, match="valid: grl, copy"):
        ddpg.ddpg_init(3, 1, [16, 8], gens([4]), "cpu", target_init="fresh")


# ---- the flat buffers and the written-out backward passes ---------------------------------------


def test_written_out_backward_equals_autograd_for_the_paper_networks():
    from lqrrepro.learn import nets

    S, B = 3, 16
    q_net = init_q_net(4, [400, 300], gens([1, 2, 3]))
    assert isinstance(q_net, nets.Net) and q_net.flat.shape[1] % nets.ALIGN == 0
    x, gy = torch.rand(S, B, 4), torch.randn(S, B, 1)
    auto = {k: v.detach().clone().requires_grad_(True) for k, v in q_net.items()}
    ref = torch.autograd.grad((nets.mlp(auto, x) * gy).sum(), list(auto.values()))
    with torch.no_grad():
        y, inputs = nets.mlp_forward(q_net, x)
        assert torch.equal(y, nets.mlp(q_net, x))
        grads = nets.gradient_buffer(q_net)
        nets.mlp_backward(q_net, inputs, y, gy, grads)
    for k, r in zip(auto, ref, strict=True):
        torch.testing.assert_close(grads[k], r, rtol=1e-6, atol=1e-7)
    # the DDPG critic: parameter gradients and the action-input gradient; the actor through tanh
    crit = init_critic(3, 1, [400, 300], gens([4, 5, 6]))
    actor = nets.init_actor(3, 1, [400, 300], gens([7, 8, 9]))
    feat, gq = torch.rand(S, B, 3), torch.randn(S, B)
    c_auto = {k: v.detach().clone().requires_grad_(True) for k, v in crit.items()}
    a_auto = {k: v.detach().clone().requires_grad_(True) for k, v in actor.items()}
    mu_auto = nets.mlp(a_auto, feat, out="tanh")
    q_auto = nets.critic(c_auto, feat, mu_auto)
    ref = torch.autograd.grad((q_auto * gq).sum(), [*c_auto.values(), *a_auto.values()])
    with torch.no_grad():
        mu, a_inputs = nets.mlp_forward(actor, feat, out="tanh")
        q, c_inputs = nets.critic_forward(crit, feat, mu)
        assert torch.equal(q, nets.critic(crit, feat, mu))
        c_grads, a_grads = nets.gradient_buffer(crit), nets.gradient_buffer(actor)
        g_mu = nets.critic_backward(crit, c_inputs, gq, c_grads, action_grad=True)
        nets.mlp_backward(actor, a_inputs, mu, g_mu, a_grads, out="tanh")
    got = [*c_grads.values(), *a_grads.values()]
    for name, g, r in zip([*crit, *actor], got, ref, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-5, atol=1e-7, msg=name)


def test_flat_adam_a_seed_alone_equals_that_seed_among_others_at_other_step_counts():
    from lqrrepro.learn import nets

    cohort = init_q_net(4, [400, 300], gens([0, 1, 2, 3]))
    alone = init_q_net(4, [400, 300], gens([2]))
    state, state_alone = adam_init(cohort), adam_init(alone)
    state.step.copy_(torch.tensor([5, 0, 0, 9]))  # seed 2 shares its step count with seed 1 only
    g = torch.Generator().manual_seed(1)
    for t in range(3):
        grads = nets.zeros_like_net(cohort)  # the padding of each segment stays zero
        for k in grads:
            grads[k].normal_(generator=g)
        one = nets.zeros_like_net(alone)
        one.flat.copy_(grads.flat[2:3])
        mask = torch.tensor([True, t != 1, True, t == 0])
        adam_step(cohort, grads, state, mask, 1e-3)
        adam_step(alone, one, state_alone, torch.tensor([True]), 1e-3)
    for k in cohort:
        assert torch.equal(cohort[k][2], alone[k][0]), k
        assert torch.equal(state.m[k][2], state_alone.m[k][0]), k
    assert state.step.tolist() == [8, 2, 3, 10] and state_alone.step.tolist() == [3]


def test_flat_adam_all_seeds_at_once_equals_masked_groups_bit_for_bit():
    from lqrrepro.learn import nets

    together = init_q_net(4, [400, 300], gens([0, 1, 2]))
    grouped = nets.clone(together)
    state, state_grouped = adam_init(together), adam_init(grouped)
    g = torch.Generator().manual_seed(3)
    for _ in range(3):
        grads = nets.zeros_like_net(together)  # a new gradient buffer each step, as a caller from elsewhere
        for k in grads:
            grads[k].normal_(generator=g)
        adam_step(together, grads, state, torch.tensor([True, True, True]), 1e-3)  # one whole-buffer call
        adam_step(grouped, grads, state_grouped, torch.tensor([True, False, True]), 1e-3)
        adam_step(grouped, grads, state_grouped, torch.tensor([False, True, False]), 1e-3)
    assert torch.equal(together.flat, grouped.flat)
    assert torch.equal(state.m.flat, state_grouped.m.flat) and torch.equal(state.v.flat, state_grouped.v.flat)
    assert state.step.tolist() == state_grouped.step.tolist() == [3, 3, 3]


# ---- the opt-in bf16 matrix products (network.matmul_precision) ---------------------------------


def _low_is_fresh(net) -> bool:
    """The bf16 copies the products read equal the fp32 master weights rounded now (no stale cache), for
    the 400 x 300 layer; the small layers are read in fp32."""
    from lqrrepro.learn.nets import matmul_weights

    low = matmul_weights(net)
    assert low["w1"].dtype == torch.bfloat16 and low["w0"].dtype == low["w2"].dtype == torch.float32
    return all(torch.equal(low[k], net[k].to(low[k].dtype)) for k in net)


def test_bf16_dqn_keeps_fp32_state_reads_fresh_bf16_weights_and_stays_close_to_fp32():
    batch = random_batch(3, 16, 2, 3, 1)
    mask = torch.tensor([True, False, True])
    fp32 = dqn.dqn_init(4, [400, 300], gens([0, 1, 2]), "cpu")
    bf16 = dqn.dqn_init(4, [400, 300], gens([0, 1, 2]), "cpu", precision="bf16")
    loss32, loss16 = _dqn_update(fp32, batch, mask, interval=2), _dqn_update(bf16, batch, mask, interval=2)
    # the products differ in their last bits, the loss does not move by more than bf16's rounding
    assert not torch.equal(loss32, loss16)
    torch.testing.assert_close(loss16, loss32, rtol=2e-2, atol=0.0)
    for u in range(1, 6):  # Adam steps, a masked seed, hard target copies every 2nd update
        _dqn_update(bf16, random_batch(3, 16, 2, 3, 1, seed=u), mask, interval=2)
        assert _low_is_fresh(bf16.q_net) and _low_is_fresh(bf16.q_target), u
    for tensors in (bf16.q_net, bf16.adam.m, bf16.adam.v):
        assert all(t.dtype == torch.float32 for t in tensors.values())  # master weights and moments
    before = bf16.q_net.flat[1].clone()
    _dqn_update(bf16, batch, mask)
    assert torch.equal(bf16.q_net.flat[1], before)  # a masked seed stays bit-identical in bf16 too


def test_bf16_ddpg_targets_and_test_policy_read_fresh_bf16_weights():
    learner = ddpg.ddpg_init(3, 1, [400, 300], gens([0, 1]), "cpu", target_init="grl", tau=0.01,
                             precision="bf16")  # fmt: skip
    for u in range(1, 5):
        ddpg.ddpg_update(learner, random_batch(2, 16, 2, 3, 1, seed=u), torch.ones(2, dtype=torch.bool),
                         **_ddpg_kwargs(interval=2))  # fmt: skip
        for net in (learner.actor, learner.critic, learner.actor_target, learner.critic_target):
            assert net.precision == "bf16" and _low_is_fresh(net), u
    from lqrrepro.learn.nets import select

    policy = select(learner.actor, torch.tensor([1]))
    assert policy.precision == "bf16" and torch.equal(policy.flat[0], learner.actor.flat[1])
