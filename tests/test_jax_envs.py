"""The jittable environments against their definitions: CartPole against gymnasium's CartPole-v1 step by step,
MemoryChain against bsuite's episode (rtrrl/envs/memory_chain.py's docstring), the Meta-RL input wrapper and
the gymnasium adapter's reset chain."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.envs.cartpole import CartPole, CartPoleState
from rtrrl.envs.functional import GymAdapter, PreviousActionReward, next_reset_key, reset_chain
from rtrrl.envs.memory_chain import MemoryChain, MemoryChainState


def balancing(obs, rng):
    """Push towards the pole's fall, now and then at random: long episodes (truncations) and short ones."""
    return int(rng.random() < 0.5) if rng.random() < 0.2 else int(obs[2] + 0.5 * obs[3] > 0)


def test_cartpole_steps_as_gymnasiums_cartpole_v1():
    """From gymnasium's state, the same action gives the same next state (ours: float64, to rounding), observation
    (masked or not), reward, termination and truncation, step after step of episodes that end both ways; each
    step starts from gymnasium's state (a long episode amplifies the last bits)."""
    with jax.enable_x64(True):
        ours, masked = CartPole(positions_only=False, dtype="float64"), CartPole(dtype="float64")
        step = jax.jit(ours.step)
        reference = gym.make("CartPole-v1")
        rng, ends = np.random.default_rng(0), {"terminated": 0, "truncated": 0}
        for episode in range(6):
            obs, _ = reference.reset(seed=episode)
            t, done = 0, False
            while not done:
                action = balancing(obs, rng) if episode % 2 == 0 else int(rng.random() < 0.5)
                state = CartPoleState(jnp.asarray(reference.unwrapped.state, jnp.float64), jnp.int32(t))
                obs, reward, terminated, truncated, _ = reference.step(action)
                state, mine, r, term, trunc = step(state, jnp.int32(action))
                np.testing.assert_allclose(state.physics, reference.unwrapped.state, rtol=1e-12, atol=1e-15)
                np.testing.assert_allclose(np.asarray(mine), obs, rtol=1e-6, atol=1e-12)
                np.testing.assert_array_equal(masked.observe(state.physics), np.asarray(mine)[[0, 2]])
                assert (float(r), bool(term), bool(trunc)) == (reward, terminated, truncated)
                done, t = terminated or truncated, t + 1
            ends["terminated" if terminated else "truncated"] += 1
        assert ends["terminated"] >= 2 and ends["truncated"] >= 1, ends


def test_cartpole_starts_uniformly_near_upright():
    starts = jax.vmap(lambda k: CartPole().reset(k)[0].physics)(jax.random.split(jax.random.PRNGKey(0), 4000))
    starts = np.asarray(starts)
    assert np.all(np.abs(starts) <= 0.05) and np.all(np.abs(starts).max(axis=0) > 0.049)
    np.testing.assert_allclose(starts.mean(axis=0), 0.0, atol=0.003)
    assert CartPole().obs_size == 2 and CartPole(positions_only=False).obs_size == 4


@pytest.mark.parametrize("length", [1, 4])
@pytest.mark.parametrize("context", [0, 1])
def test_memory_chain_episode_is_bsuites(length, context):
    """L + 1 actions; each step shows the observation of the time before it (the context at reset and after the
    first action); rewards 0 until the last action, which earns +1 if it equals the context bit, else −1."""
    env = MemoryChain(length)
    for last_action in (0, 1):
        state = MemoryChainState(jnp.array([context], jnp.int32), jnp.int32(0), jnp.int32(0))
        np.testing.assert_array_equal(env.observe(state), [1.0, 0.0, 2 * context - 1])
        for k in range(1, length + 2):
            action = last_action if k == length + 1 else 1 - last_action  # earlier actions do not matter
            state, obs, reward, terminated, truncated = env.step(state, jnp.int32(action))
            np.testing.assert_allclose(obs, [1 - (k - 1) / length, 0.0, (2 * context - 1) if k == 1 else 0.0])
            expected = 0.0 if k <= length else (1.0 if last_action == context else -1.0)
            assert (float(reward), bool(terminated), bool(truncated)) == (expected, k == length + 1, False)


def test_memory_chain_shows_the_query_before_the_last_action_and_judges_that_bit():
    env = MemoryChain(3, num_bits=3)
    state = MemoryChainState(jnp.array([1, 0, 1], jnp.int32), jnp.int32(1), jnp.int32(0))
    np.testing.assert_array_equal(env.observe(state), [1.0, 0.0, 1.0, -1.0, 1.0])
    seen = []
    for _ in range(4):
        state, obs, reward, terminated, _ = env.step(state, jnp.int32(0))  # bit 1 of the context is 0
        seen.append(np.asarray(obs))
    np.testing.assert_allclose(seen[2], [1 / 3, 1.0, 0.0, 0.0, 0.0])  # the query q = 1, at τ = L − 1
    assert [s[1] for s in seen] == [0.0, 0.0, 1.0, 0.0]
    assert float(reward) == 1.0 and bool(terminated)
    contexts = jax.vmap(lambda k: MemoryChain(4).reset(k)[0].context)(jax.random.split(jax.random.PRNGKey(0), 4000))
    assert abs(float(jnp.mean(contexts)) - 0.5) < 0.03


def test_previous_action_and_reward_join_the_observation():
    env = PreviousActionReward(MemoryChain(2))
    assert env.obs_size == 3 + 2 + 1
    state, obs = env.reset(jax.random.PRNGKey(0))
    context = float(obs[2])
    np.testing.assert_array_equal(obs[3:], [0.0, 0.0, 0.0])
    state, obs, *_ = env.step(state, jnp.int32(1))
    np.testing.assert_array_equal(obs[3:], [0.0, 1.0, 0.0])
    state, obs, *_ = env.step(state, jnp.int32(0))
    state, obs, reward, terminated, _ = env.step(state, jnp.int32(int(context > 0)))
    assert bool(terminated) and float(reward) == 1.0
    np.testing.assert_array_equal(obs[3:], [float(context <= 0), float(context > 0), 1.0])


def test_the_adapter_resets_along_the_functional_chain():
    env = MemoryChain(4)
    adapter = GymAdapter(env)
    key, contexts = reset_chain(7), []
    for _ in range(20):
        key, k = next_reset_key(key)
        contexts.append(float(env.reset(k)[1][2]))
    seen = [adapter.reset(seed=7)[0][2]] + [adapter.reset()[0][2] for _ in range(19)]
    assert seen == contexts and len(set(contexts)) == 2
    obs, reward, terminated, truncated, _ = adapter.step(np.int32(1))
    assert obs.dtype == np.float32 and isinstance(reward, float) and not (terminated or truncated)
