"""The recurrent PPO baseline: GAE, the truncated-BPTT replay of the rollout, and learning a memory task."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.agent import Agent
from rtrrl.envs.cue import CueRecall
from rtrrl.train.ppo import PPO, PPOConfig, gae


def test_gae_limits_are_monte_carlo_and_one_step_td():
    rng = np.random.default_rng(0)
    rewards, values, bootstrap, gamma = rng.normal(size=7), rng.normal(size=7), 0.8, 0.9
    adv, ret = gae(rewards, values, bootstrap, gamma, lam=1.0)
    discounts = gamma ** np.arange(8)
    monte_carlo = [np.sum(rewards[t:] * discounts[: 7 - t]) + discounts[7 - t] * bootstrap for t in range(7)]
    np.testing.assert_allclose(ret, monte_carlo, rtol=1e-12)
    adv0, _ = gae(rewards, values, bootstrap, gamma, lam=0.0)
    np.testing.assert_allclose(adv0, rewards + gamma * np.append(values[1:], bootstrap) - values, rtol=1e-12)
    np.testing.assert_allclose(adv, ret - values, rtol=1e-12)


def make_ppo(cell, length, **config):
    env = CueRecall(length=length)
    agent = Agent.create(2, env.action_space.low, env.action_space.high, cell=cell, hidden_size=16)
    ppo = PPO(agent.policy, PPOConfig(**config))
    state = ppo.init(jax.random.PRNGKey(1), agent.new_actor(jax.random.PRNGKey(0)),
                     agent.new_critic(jax.random.PRNGKey(2)))
    return env, ppo, state


@pytest.mark.parametrize("cell", ["lru", "ctrnn", "lrcssm"])
def test_replaying_the_chunks_from_their_stored_states_reproduces_the_rollout(cell):
    """Before any update the replayed log π and v̂ equal the rollout's: ratio 1 on every valid step,
    also across chunk borders and in the last, padded chunk (T = 50 is not a multiple of 16)."""
    env, ppo, s = make_ppo(cell, length=50, chunk=16)
    s, data, summary, _ = ppo.rollout(env, s, seed=0)
    assert summary["steps"] == 50
    n, chunks = ppo.chunks(data)
    assert n == 4 and chunks["x"].shape == (5, 16, 2)
    z, v = jax.jit(ppo.replay)(s.actor, s.critic, chunks)
    logp = jax.vmap(jax.vmap(ppo.policy.log_prob))(z, chunks["u"])
    valid = np.asarray(chunks["mask"]) > 0
    assert valid.sum() == 50
    np.testing.assert_allclose(np.asarray(logp)[valid], np.asarray(chunks["logp"])[valid], atol=1e-4)
    np.testing.assert_allclose(np.asarray(v)[valid].ravel(), data["value"], atol=1e-5)


@pytest.mark.slow
def test_ppo_learns_to_recall_a_cue():
    env, ppo, s = make_ppo("lru", length=8, gamma=0.9, lam=0.9, actor_lr=3e-3, critic_lr=3e-3,
                           penalty=0.0, chunk=8, minibatch=1)
    returns = []
    for episode in range(300):
        s, data, summary, _ = ppo.rollout(env, s, seed=0 if episode == 0 else None)
        s, _ = ppo.update(s, data)
        returns.append(summary["return"])
    first, last = np.mean(returns[:30]), np.mean(returns[-30:])
    print(f"PPO on CueRecall: first 10 % {first:.2f}, last 10 % {last:.2f}")
    assert last >= first + 3.0
    assert last >= env.memoryless_optimum() + 3.0  # it remembers the cue
    assert int(s.skipped) == 0


def test_an_update_with_zero_learning_rates_changes_nothing():
    env, ppo, s = make_ppo("lru", length=20, actor_lr=0.0, critic_lr=0.0, chunk=8)
    s, data, _, _ = ppo.rollout(env, s, seed=0)
    frozen, metrics = ppo.update(s, data)
    same = jax.tree.map(lambda a, b: bool(jnp.all(a == b)), (frozen.actor, frozen.critic), (s.actor, s.critic))
    assert all(jax.tree.leaves(same))
    assert abs(metrics["mean_approx_kl"]) < 1e-5 and metrics["mean_clip_fraction"] == 0.0


def test_both_fine_tuning_algorithms_sample_from_the_capped_behaviour_policy():
    """finetune.sigma_max reaches PPO's and RTRRL's behaviour policy (the model's own σ bound stays)."""
    from rtrrl.agent import AgentConfig
    from rtrrl.model import ModelSpec
    from rtrrl.train.lap_run import RTRRL
    from rtrrl.train.ppo import PPOLaps

    spec = ModelSpec("lru", 8, (1.0, 1.0), (3,))
    model = spec.build(jax.random.PRNGKey(0))
    assert PPOLaps(PPOConfig(sigma_max=0.1)).driver(spec, model, 0, None).ppo.policy.sigma_max == 0.1
    assert RTRRL(AgentConfig(sigma_max=0.1)).driver(spec, model, 0, None).agent.agent.policy.sigma_max == 0.1
    assert PPOLaps(PPOConfig()).driver(spec, model, 0, None).ppo.policy.sigma_max == spec.policy.sigma_max


def test_correlated_exploration_noise_is_refused_for_ppo():
    """finetune.noise_correlation is RTRRL's; PPO's ratio assumes white noise, so it stops with the key's name."""
    from rtrrl.config import FinetuneConfig, PPOParams

    with pytest.raises(ValueError, match="finetune.noise_correlation"):
        PPOConfig.of(FinetuneConfig(noise_correlation=0.9), PPOParams())
    assert PPOConfig.of(FinetuneConfig(), PPOParams()).sigma_max is None
