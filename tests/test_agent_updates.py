"""The agent's update rule: penalty, entropy bonus, schedules, the non-finite guard and the flat step."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rtrrl.agent import STEP_METRICS, Agent, AgentConfig
from rtrrl.optim import Optimizer, Schedule

F = jnp.bool_(False)


def rates(actor: float, critic: float, adam: bool = False) -> dict:
    """AgentConfig's optimiser specs at constant rates."""
    return {"actor_optimizer": Optimizer(Schedule(actor), adam), "critic_optimizer": Optimizer(Schedule(critic), adam)}


def make(config, cell="lru", obs=3):
    agent = Agent.create(obs, [-1.0, 0.0], [1.0, 1.0], cell=cell, hidden_size=8, config=config)
    s = agent.init(jax.random.PRNGKey(0))
    s, _ = agent.begin(s, jnp.ones(obs))
    return agent, s


def flat_params(net):
    return jnp.concatenate([leaf.ravel() for leaf in jax.tree.leaves(net)])


def test_penalty_gradient_is_the_gradient_of_the_squared_distance():
    agent, s = make(AgentConfig(penalty=0.3))
    moved = jax.tree.map(lambda p: p + 0.1 * jnp.cos(p), s.actor)
    expected = jax.grad(lambda a: 0.3 * sum(jnp.sum((x - y) ** 2) for x, y in
                                            zip(jax.tree.leaves(a), jax.tree.leaves(s.actor_pre))))(moved)
    got = agent.penalty_gradient(moved, s.actor_pre)
    np.testing.assert_allclose(flat_params(got), flat_params(expected), rtol=1e-5, atol=1e-7)


def test_penalty_alone_pulls_the_actor_back_to_its_start():
    config = AgentConfig(**rates(0.5, 0.0), penalty=0.5, gamma=0.0)
    agent, s = make(config)
    s = s._replace(actor=jax.tree.map(lambda p: p + 0.2, s.actor))
    reward = float(s.critic_rec.z[0])  # δ = r − v̂ = 0: only the penalty acts
    before = float(jnp.linalg.norm(flat_params(s.actor) - flat_params(s.actor_pre)))
    s, _, m = agent.step(s, jnp.ones(3), reward, F, F, jnp.ones(3))
    assert abs(float(m[0])) < 1e-6
    after = float(jnp.linalg.norm(flat_params(s.actor) - flat_params(s.actor_pre)))
    np.testing.assert_allclose(after, before * (1 - 2 * 0.5 * 0.5), rtol=1e-4)


def test_step_metrics_report_the_distance_from_the_clone_and_sigma():
    config = AgentConfig(**rates(1e-2, 1e-2), penalty=0.0)
    agent, s = make(config)
    assert agent.metric_names == STEP_METRICS + ("sigma_0", "sigma_1")
    for t in range(3):
        s, _, m = agent.step(s, jnp.full(3, 0.3 * t), 1.0, F, F, jnp.ones(3))
    named = dict(zip(agent.metric_names, np.asarray(m)))
    distance = float(jnp.linalg.norm(flat_params(s.actor) - flat_params(s.actor_pre)))
    assert distance > 0 and named["param_distance"] == pytest.approx(distance, rel=1e-5)
    sigma = np.asarray(agent.policy.split(s.actor_rec.z)[1])
    np.testing.assert_allclose([named["sigma_0"], named["sigma_1"]], sigma, rtol=1e-6)


def test_episode_log_compares_the_first_value_with_the_discounted_return():
    from rtrrl.train.online import EpisodeLog

    log = EpisodeLog(("td_error", "value"), gamma=0.5)
    for r, v in [(1.0, 4.0), (2.0, 9.0), (4.0, 9.0)]:
        log.add(r, {}, (), np.array([-0.5, v]))
    summary = log.summary()
    assert summary["first_value"] == 4.0 and summary["discounted_return"] == 1.0 + 0.5 * 2.0 + 0.25 * 4.0
    assert summary["mean_abs_td_error"] == 0.5 and summary["mean_value"] == pytest.approx(22.0 / 3)


def test_entropy_bonus_increases_entropy():
    config = AgentConfig(**rates(1e-2, 0.0), penalty=0.0, entropy=1.0, gamma=0.0)
    agent, s = make(config)
    rec = s.actor_rec
    reward = float(s.critic_rec.z[0])
    s2, _, _ = agent.step(s, jnp.ones(3), reward, F, F, jnp.ones(3))
    z_before = s.actor.readout(s.actor.cell.output(rec.state, rec.x))
    z_after = s2.actor.readout(s2.actor.cell.output(rec.state, rec.x))
    assert float(agent.policy.entropy(z_after)) > float(agent.policy.entropy(z_before)) + 1e-4


def test_warmup_and_decay_schedules():
    sched = Schedule(1e-3, warmup_steps=100, decay="linear", decay_steps=1000, final_fraction=0.0).optax()
    np.testing.assert_allclose([sched(0), sched(50), sched(100), sched(600), sched(1100)],
                               [0.0, 5e-4, 1e-3, 5e-4, 0.0], atol=1e-9)
    delayed = Schedule(1e-3, warmup_steps=100, delay_steps=200).optax()
    np.testing.assert_allclose([delayed(0), delayed(199), delayed(250), delayed(300), delayed(5000)],
                               [0.0, 0.0, 5e-4, 1e-3, 1e-3], atol=1e-9)
    with pytest.raises(ValueError, match="learning rate"):
        Schedule(-1.0)


@pytest.mark.parametrize("adam", [False, True])
def test_each_networks_optimizer_ascends_as_optax_descends_the_negated_direction(adam):
    """`Optimizer.build` is an optax transformation of the ascent direction: plain SGD adds α_t·d, Adam adds
    what optax.adam takes for the gradient −d, and α_t follows the schedule (here a 2-step delay)."""
    directions = [jnp.array([1.0, -2.0]) * (-1.0) ** t for t in range(20)]
    rule = Optimizer(Schedule(1e-3, delay_steps=2), adam).build()
    reference = optax.chain(optax.scale_by_adam() if adam else optax.identity(),
                            optax.scale_by_schedule(lambda t: jnp.where(t < 2, 0.0, -1e-3)))
    ours, state, ref, ref_state = jnp.zeros(2), rule.init(jnp.zeros(2)), jnp.zeros(2), reference.init(jnp.zeros(2))
    for d in directions:
        update, state = rule.update(d, state, ours)
        ours = optax.apply_updates(ours, update)
        ref_update, ref_state = reference.update(-d, ref_state, ref)
        ref = optax.apply_updates(ref, ref_update)
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-12)
    if not adam:
        np.testing.assert_allclose(ours, 1e-3 * sum(directions[2:]), rtol=1e-6)


def test_agent_config_rejects_out_of_range_values():
    with pytest.raises(ValueError, match="lambda_actor"):
        AgentConfig(lambda_actor=1.5)
    with pytest.raises(ValueError, match="penalty"):
        AgentConfig(penalty=-1.0)


def test_non_finite_steps_are_skipped_then_parameters_restored():
    agent, s = make(AgentConfig(**rates(1e-3, 1e-3), max_skips=3))
    good_actor = flat_params(s.actor)
    step = jax.jit(agent.step)
    x = jnp.ones(3)
    s, _, _ = step(s, x, 1.0, F, F, x)  # one finite step: parameters move
    moved_actor = flat_params(s.actor)
    assert not np.allclose(moved_actor, good_actor)
    for _ in range(2):
        s, a, m = step(s, x, jnp.nan, F, F, x)
        assert bool(m[STEP_METRICS.index("skipped")]) and not bool(m[STEP_METRICS.index("restored")])
        np.testing.assert_array_equal(flat_params(s.actor), moved_actor)  # the bad update was not applied
        assert np.all(np.isfinite(np.asarray(a)))
    s, a, m = step(s, x, jnp.nan, F, F, x)  # third skip in a row: back to the last good snapshot
    assert bool(m[STEP_METRICS.index("restored")])
    np.testing.assert_array_equal(flat_params(s.actor), good_actor)
    assert int(s.skips_total) == 3 and int(s.restores) == 1 and int(s.skips_in_row) == 0
    s, _, m = step(s, x, 1.0, F, F, x)
    assert not bool(m[STEP_METRICS.index("skipped")]) and np.all(np.isfinite(flat_params(s.actor)))


@pytest.mark.parametrize("net", ["actor_rec", "critic_rec"])
def test_a_non_finite_state_restarts_both_networks_with_the_parameters_unchanged(net):
    agent, s = make(AgentConfig(**rates(1e-3, 1e-3)))
    rec = getattr(s, net)
    s = s._replace(**{net: rec._replace(state=jax.tree.map(lambda a: jnp.full_like(a, jnp.inf), rec.state))})
    x, x_start = jnp.ones(3), -jnp.ones(3)
    s2, a, m = jax.jit(agent.step)(s, x, 1.0, F, F, x_start)
    assert bool(m[STEP_METRICS.index("skipped")]) and int(s2.skips_total) == 1
    np.testing.assert_array_equal(flat_params(s2.actor), flat_params(s.actor))
    np.testing.assert_array_equal(flat_params(s2.critic), flat_params(s.critic))
    fresh, _ = agent.begin(s, x_start)  # both networks restarted at x_start, traces cleared
    for name in ("actor_rec", "critic_rec"):
        for got, want in zip(jax.tree.leaves(getattr(s2, name)), jax.tree.leaves(getattr(fresh, name)), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert np.all(np.isfinite(np.asarray(a)))
    assert all(float(jnp.abs(e).max()) == 0.0 for e in jax.tree.leaves((s2.e_actor, s2.e_critic)))


def test_a_restore_restarts_the_networks_with_the_restored_parameters():
    agent, s = make(AgentConfig(**rates(1e-3, 1e-3), max_skips=2))
    good = s.critic
    # finite, overflows z
    huge = eqx.tree_at(lambda n: n.readout.weight, good, jnp.full_like(good.readout.weight, 3e38))
    s = s._replace(critic=huge)
    x = jnp.ones(3)
    step = jax.jit(agent.step)
    s, _, m = step(s, x, 1.0, F, F, x)
    assert bool(m[STEP_METRICS.index("skipped")]) and not bool(m[STEP_METRICS.index("restored")])
    s, _, m = step(s, x, 1.0, F, F, x)  # second skip in a row: restore, and restart with the good critic
    assert bool(m[STEP_METRICS.index("restored")])
    np.testing.assert_array_equal(flat_params(s.critic), flat_params(good))
    fresh, _ = agent.begin(s, x)
    np.testing.assert_allclose(s.critic_rec.z, fresh.critic_rec.z, rtol=1e-6)
    assert np.all(np.isfinite(np.asarray(s.critic_rec.z)))


@pytest.mark.parametrize("cell", ["ctrnn", "lru", "lrcssm"])
def test_flat_compiled_step_matches_the_pytree_step(cell):
    agent, s = make(AgentConfig(**rates(1e-3, 1e-3, adam=True)), cell=cell)
    compiled = agent.compile(s)
    buffers = compiled.pack(s)
    x = jnp.linspace(-1, 1, 3)
    for t in range(3):
        buffers, a_flat, m_flat = compiled.step(buffers, x * t, 0.5, F, jnp.bool_(t == 1), -x)
        s, a, m = agent.step(s, x * t, 0.5, F, jnp.bool_(t == 1), -x)
        np.testing.assert_allclose(a_flat, a, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(m_flat, m, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(flat_params(compiled.unpack(buffers).actor), flat_params(s.actor), rtol=1e-5, atol=1e-6)


def test_vmapped_agents_step_like_separate_agents_with_episode_ends_in_some():
    config = AgentConfig(**rates(1e-3, 1e-3, adam=True))
    agent = Agent.create(3, [-1.0, 0.0], [1.0, 1.0], cell="lru", hidden_size=8, config=config)
    states = [agent.init(jax.random.PRNGKey(i)) for i in range(3)]
    single, batched = agent.compile(states[0]), agent.compile(states[0], vmapped=True)
    x = jnp.linspace(-1, 1, 9).reshape(3, 3)
    separate = [single.begin(single.pack(s), x[i])[0] for i, s in enumerate(states)]
    stacked = batched.begin(jax.tree.map(lambda *b: jnp.stack(b), *[single.pack(s) for s in states]), x)[0]
    # t = 0: nobody's episode ends; t = 1: agent 1 truncates; t = 2: agents 0 and 2 terminate
    ends = [(F, F, F), (F, True, F), (True, F, True)]
    for t, terminated_or_truncated in enumerate(ends):
        done = jnp.array(terminated_or_truncated)
        term, trunc = done & (t == 2), done & (t == 1)
        obs, start = x * (t + 1), -x * (t + 2)
        stacked, a_b, m_b = batched.step(stacked, obs, jnp.full(3, 0.5), term, trunc, start)
        for i in range(3):
            separate[i], a, m = single.step(separate[i], obs[i], 0.5, term[i], trunc[i], start[i])
            np.testing.assert_allclose(a_b[i], a, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(m_b[i], m, rtol=1e-4, atol=1e-6)
    for i in range(3):
        got = jax.tree.map(lambda b, i=i: b[i], stacked)
        np.testing.assert_allclose(flat_params(batched.unpack(got).critic_rec),
                                   flat_params(single.unpack(separate[i]).critic_rec), rtol=1e-5, atol=1e-6)


def test_sigma_max_caps_the_behaviour_policy_that_samples_and_learns():
    """With `sigma_max` the agent samples, scores and reports σ ≤ the cap; without it the head's σ is larger."""
    free, s_free = make(AgentConfig())
    capped, s_cap = make(AgentConfig(sigma_max=0.1))
    z = s_free.actor_rec.z.at[2:].set(3.0)  # softplus(3) + σ_min ≈ 3.1, above σ_max = 2 and the cap
    assert np.all(np.asarray(free.policy.split(z)[1]) == pytest.approx(2.0))
    assert np.all(np.asarray(capped.policy.split(z)[1]) == pytest.approx(0.1))
    s_cap = s_cap._replace(actor_rec=s_cap.actor_rec._replace(z=z))
    draws = np.stack([np.asarray(capped.policy.sample(jax.random.PRNGKey(i), z)) for i in range(200)])
    assert draws.std(axis=0) == pytest.approx([0.1, 0.1], rel=0.2)
    _, _, m = capped.step(s_cap, jnp.ones(3), 0.0, F, F, jnp.ones(3))
    named = dict(zip(capped.metric_names, np.asarray(m)))
    assert max(named["sigma_0"], named["sigma_1"]) <= 0.1 + 1e-6
    with pytest.raises(ValueError, match="sigma_max"):
        AgentConfig(sigma_max=0.0)


def test_policy_kl_matches_a_monte_carlo_estimate_of_the_squashed_policies():
    """KL(π_z ‖ π_ref) of the tanh-squashed policies, estimated from samples as E[log π_z(a) − log π_ref(a)]."""
    agent, _ = make(AgentConfig())
    z, z_ref = jnp.array([0.3, -0.2, -1.0, 0.4]), jnp.array([0.1, 0.2, -0.5, -0.3])
    u = jax.vmap(lambda k: agent.policy.sample(k, z))(jax.random.split(jax.random.PRNGKey(1), 200_000))
    log_ratio = jax.vmap(lambda u: agent.policy.log_prob(z, u) - agent.policy.log_prob(z_ref, u))(u)
    assert float(agent.policy.kl(z, z_ref)) == pytest.approx(float(jnp.mean(log_ratio)), abs=5e-3)
    assert float(agent.policy.kl(z, z)) == pytest.approx(0.0, abs=1e-6)


def test_the_anchor_pulls_the_actors_action_distribution_back_to_the_clones():
    """With δ = 0 and no penalty, one SGD step of the anchor lowers the KL from the pretrained actor at the same
    state, and its readout-bias gradient is −β_π ∂KL/∂z. kl_reference is the KL against the clone run from the
    start on the same inputs."""
    config = AgentConfig(**rates(1e-2, 0.0), penalty=0.0, anchor=0.5, gamma=0.0)
    agent, s = make(config)
    assert agent.metric_names == STEP_METRICS + ("kl_reference", "sigma_0", "sigma_1")
    moved = eqx.tree_at(lambda a: a.readout.bias, s.actor, s.actor.readout.bias + jnp.array([0.4, -0.3, 0.5, 0.2]))
    s = s._replace(actor=moved)
    s, _ = agent.begin(s, jnp.ones(3))
    _, g_direct = agent.actor_gradients(s)
    expected = -0.5 * jax.grad(agent.policy.kl)(s.actor_rec.z, s.reference_rec.z)
    np.testing.assert_allclose(g_direct.readout.bias, expected, rtol=1e-5)

    rec, kl = s.actor_rec, lambda actor: float(agent.policy.kl(actor.readout(actor.cell.output(rec.state, rec.x)),
                                                                s.reference_rec.z))
    s2, _, m = agent.step(s, jnp.full(3, 0.5), float(s.critic_rec.z[0]), F, F, jnp.ones(3))
    assert abs(float(m[0])) < 1e-6 and kl(s2.actor) < kl(s.actor) - 1e-3
    # the clone's own forward pass over the same inputs
    state, _ = s.actor_pre.step(s.actor_pre.cell.init_state(), jnp.ones(3), True)
    _, z_ref = s.actor_pre.step(state, jnp.full(3, 0.5), False)
    named = dict(zip(agent.metric_names, np.asarray(m)))
    assert named["kl_reference"] == pytest.approx(float(agent.policy.kl(s2.actor_rec.z, z_ref)), rel=1e-5)
