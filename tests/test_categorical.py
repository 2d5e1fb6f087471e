"""The categorical policy family: a proper distribution, its score, and the agent's traces of it against BPTT.

As tests/test_agent_traces.py does for the tanh-Gaussian: with learning rates 0, after k transitions of one
episode e_A = Σ_{j<k} (γλ_A)^{k−1−j} ∇θ log π(a_j | x_0..x_j), each gradient `jax.grad` through an unrolled
`lax.scan` of the plain network step (float64).
"""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.agent import Agent, AgentConfig
from rtrrl.checkpoint import load_model, save_model
from rtrrl.model import ModelSpec
from rtrrl.optim import Optimizer, Schedule
from rtrrl.policy import Categorical, TanhGaussian, policy_for_space
from tests.test_agent_traces import OBS, RESET_AT, T, assert_trees_close, unrolled

POLICY = Categorical(3)
Z = jnp.array([0.5, -1.0, 2.0])
CELLS = [("lru", {}), ("lrcssm", {}), ("ctrnn", {"rule": "rtrl"})]


def test_probabilities_sum_to_one_and_samples_follow_them():
    p = np.exp([float(POLICY.log_prob(Z, jnp.int32(a))) for a in range(3)])
    np.testing.assert_allclose(p.sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(p, np.asarray(POLICY.diagnostics(Z)), rtol=1e-6)
    samples = jax.vmap(lambda k: POLICY.sample(k, Z))(jax.random.split(jax.random.PRNGKey(0), 100_000))
    assert samples.dtype == jnp.int32
    np.testing.assert_allclose(np.bincount(np.asarray(samples), minlength=3) / 100_000, p, atol=0.005)
    assert int(POLICY.mode(Z)) == 2 and int(POLICY.squash(jnp.int32(1))) == 1


def test_score_entropy_and_kl_are_the_categorical_ones():
    """∂ log π(a)/∂z = onehot(a) − softmax(z); H = −Σ p log p; KL(p ‖ q) = Σ p log(p/q)."""
    p = np.asarray(jax.nn.softmax(Z))
    for a in range(3):
        np.testing.assert_allclose(jax.grad(POLICY.log_prob)(Z, jnp.int32(a)), np.eye(3)[a] - p, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(POLICY.entropy(Z), -(p * np.log(p)).sum(), rtol=1e-6)
    z_ref = jnp.array([0.0, 0.3, -0.2])
    q = np.asarray(jax.nn.softmax(z_ref))
    np.testing.assert_allclose(POLICY.kl(Z, z_ref), (p * np.log(p / q)).sum(), rtol=1e-5)
    assert float(POLICY.kl(Z, Z)) == pytest.approx(0.0, abs=1e-7)


def test_the_family_follows_the_action_space():
    assert policy_for_space(gym.spaces.Discrete(4)) == Categorical(4)
    assert policy_for_space(gym.spaces.Box(-2.0, 1.0, (2,))) == TanhGaussian((2.0, 2.0))
    with pytest.raises(ValueError, match="starts"):
        policy_for_space(gym.spaces.Discrete(2, start=1))
    with pytest.raises(ValueError, match="caps a Gaussian"):
        Categorical(2).capped(0.5)
    with pytest.raises(ValueError, match="AR"):
        Agent.for_space(3, gym.spaces.Discrete(2), config=AgentConfig(noise_correlation=0.5))
    agent = Agent.for_space(3, gym.spaces.Discrete(5), cell="lru", hidden_size=4)
    assert agent.new_actor(jax.random.PRNGKey(0)).out_size == 5
    assert agent.metric_names[-5:] == tuple(f"prob_{i}" for i in range(5))


def test_a_categorical_model_survives_its_checkpoint(tmp_path):
    spec = ModelSpec("ctrnn", 8, (), (3,), cell_options={"rule": "rflo"}, actions=3)
    model = spec.build(jax.random.PRNGKey(1))
    assert spec.policy == Categorical(3) and model.actor.out_size == 3
    loaded, restored, _ = load_model(save_model(tmp_path / "m.eqx", spec, model))
    assert loaded == spec
    for a, b in zip(jax.tree.leaves(model), jax.tree.leaves(restored), strict=True):
        np.testing.assert_array_equal(a, b)
    continuous = ModelSpec("lru", 8, (1.0,), (3,))
    assert "actions" not in continuous.to_json() and ModelSpec.from_json(continuous.to_json()) == continuous


@pytest.mark.parametrize("cell,options", CELLS, ids=[c for c, _ in CELLS])
def test_categorical_eligibility_traces_equal_discounted_bptt_gradients(cell, options):
    with jax.enable_x64(True):
        frozen = Optimizer(Schedule(0.0))
        gamma, lam = 0.9, 0.8
        config = AgentConfig(gamma=gamma, lambda_actor=lam, lambda_critic=lam, actor_optimizer=frozen,
                             critic_optimizer=frozen, penalty=0.0)
        agent = Agent.for_space(OBS, gym.spaces.Discrete(3), cell=cell, hidden_size=8, config=config, **options)
        s = agent.init(jax.random.PRNGKey(0), dtype=jnp.float64)
        key_x, key_u = jax.random.split(jax.random.PRNGKey(1))
        xs = jax.random.normal(key_x, (T + 1, OBS), jnp.float64)
        actions = jax.random.randint(key_u, (T + 1,), 0, 3).astype(jnp.int32)  # the fixed action sequence
        padded = jnp.zeros((T + 1, OBS), jnp.float64)

        def bptt(actor, seg):
            inputs = padded.at[: seg.stop - seg.start].set(xs[seg])
            grad = jax.jit(jax.grad(lambda net, j, a: agent.policy.log_prob(unrolled(net, inputs)[j], a)))
            e = jax.tree.map(jnp.zeros_like, actor)
            for j, a in enumerate(actions[seg]):
                e = jax.tree.map(lambda e, g: gamma * lam * e + g, e, grad(actor, j, a))
            return e

        step = jax.jit(agent.step)
        s, first = agent.begin(s, xs[0])
        assert first.dtype == jnp.int32 and first.shape == ()
        episode_start = 0
        for t in range(T):
            s = s._replace(u=actions[t])
            truncated = t == RESET_AT
            s, a, _ = step(s, xs[t + 1], 0.0, jnp.bool_(False), jnp.bool_(truncated), xs[t + 1])
            assert a.dtype == jnp.int32 and 0 <= int(a) < 3
            if truncated:
                episode_start = t + 1
                continue
            assert_trees_close(s.e_actor, bptt(s.actor, slice(episode_start, t + 1)))


def test_the_gradient_clip_bounds_the_ascent_direction():
    """d ← d · min(1, c/‖d‖₂) over the network before D; no clip keeps the old rule."""
    d = {"a": jnp.array([3.0, 0.0]), "b": jnp.array([4.0])}  # ‖d‖ = 5
    clipped = Optimizer(Schedule(1.0), clip=1.0).build()
    step, _ = clipped.update(d, clipped.init(d))
    np.testing.assert_allclose(np.concatenate([step["a"], step["b"]]), [0.6, 0.0, 0.8], rtol=1e-6)
    plain = Optimizer(Schedule(1.0)).build()
    step, _ = plain.update(d, plain.init(d))
    np.testing.assert_allclose(np.concatenate([step["a"], step["b"]]), [3.0, 0.0, 4.0])
    with pytest.raises(ValueError, match="clip"):
        Optimizer(Schedule(1.0), clip=0.0)


def test_ppo_takes_the_categorical_family():
    """Rollout, replay and update of the PPO baseline with discrete actions: the replayed log π equals the
    rollout's before an update (ratio 1), and an update moves the actor."""
    from rtrrl.envs.functional import GymAdapter
    from rtrrl.envs.memory_chain import MemoryChain
    from rtrrl.train.ppo import PPO, PPOConfig

    env = GymAdapter(MemoryChain(20))
    agent = Agent.for_space(3, env.action_space, cell="lru", hidden_size=8)
    ppo = PPO(agent.policy, PPOConfig(chunk=8, minibatch=2, penalty=0.0, actor_lr=1e-2))
    s = ppo.init(jax.random.PRNGKey(1), agent.new_actor(jax.random.PRNGKey(0)), agent.new_critic(jax.random.PRNGKey(2)))
    s, data, summary, _ = ppo.rollout(env, s, seed=0)
    assert summary["steps"] == 21 and data["u"].dtype == jnp.int32
    _, chunks = ppo.chunks(data)
    z, _ = jax.jit(ppo.replay)(s.actor, s.critic, chunks)
    valid = np.asarray(chunks["mask"]) > 0
    logp = jax.vmap(jax.vmap(ppo.policy.log_prob))(z, chunks["u"])
    np.testing.assert_allclose(np.asarray(logp)[valid], np.asarray(chunks["logp"])[valid], atol=1e-5)
    updated, metrics = ppo.update(s, data)
    assert int(updated.skipped) == 0 and np.isfinite(metrics["mean_value_loss"])
    moved = [float(jnp.abs(a - b).max()) for a, b in zip(jax.tree.leaves(updated.actor), jax.tree.leaves(s.actor),
                                                         strict=True)]
    assert max(moved) > 1e-4


def test_the_closed_loop_evaluation_drives_a_categorical_policy():
    from rtrrl.envs.functional import GymAdapter
    from rtrrl.envs.memory_chain import MemoryChain
    from rtrrl.train.closed_loop import evaluate

    env = GymAdapter(MemoryChain(3))
    agent = Agent.for_space(3, env.action_space, cell="ctrnn", hidden_size=8, rule="rflo")
    actor = agent.new_actor(jax.random.PRNGKey(0))
    for key in (None, jax.random.PRNGKey(1)):  # the mode, then sampled actions
        episodes = evaluate(env, actor, agent.policy, [0, 1, 2], sample_key=key)
        assert [e["steps"] for e in episodes] == [4, 4, 4] and {e["return"] for e in episodes} <= {-1.0, 1.0}
        np.testing.assert_allclose([sum(e["sigma"]) for e in episodes], 1.0, rtol=1e-5)  # mean probabilities
