"""Jittable environments for vector-observation tasks, and their adapters.

A `FunctionalEnv` is a frozen, hashable description with pure functions of an explicit state, so a whole
training run can be one `lax.scan` over environment and agent (`rtrrl.train.jitted`):

    reset(key) → (state, obs),    step(state, action) → (state, obs, reward, terminated, truncated)

`step` is deterministic (the tasks here draw randomness only at reset); `truncated` is the time limit,
`terminated` the task's own end, as in gymnasium (both may be true at once). `action_space` is a gymnasium
space, from which `rtrrl.policy.policy_for_space` picks the agent's policy family.

* `PreviousActionReward`: the RTRRL paper's "Meta-RL" input [o_t, a_{t−1}, r_{t−1}] (a discrete a_{t−1}
  one-hot), zeros at an episode's first step.
* `GymAdapter`: a functional env as a gymnasium `Env` for the host loop (`rtrrl.train.online.run_episodes`). Its
  resets draw keys from one chain, key ← split(key)[0] with the reset drawn from split(key)[1], restarted at
  `reset_chain(seed)` by `reset(seed=seed)`: the chain `rtrrl.train.jitted` follows, so both runners see the same
  episodes from the same seed. The chain starts at fold_in(PRNGKey(seed), ·), not PRNGKey(seed) itself: the
  agent's `init` splits PRNGKey(seed), and JAX's partitionable split gives split(k, 2)[i] = split(k, 5)[i], so
  the first reset would have drawn from the key of the critic's initial weights.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

PyTree = Any


class FunctionalEnv(Protocol):
    obs_size: int
    action_space: gym.spaces.Space

    def reset(self, key: jax.Array) -> tuple[PyTree, jax.Array]: ...

    def step(self, state: PyTree, action: jax.Array) -> tuple[PyTree, jax.Array, jax.Array, jax.Array, jax.Array]: ...


#: The stream of a seed's environment resets (`reset_chain`).
RESET_STREAM = 0xE17


def reset_chain(seed: int) -> jax.Array:
    """The first key of seed `seed`'s reset chain."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), RESET_STREAM)


def next_reset_key(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(the chain's next key, the key of this reset): the one rule both runners draw their resets by."""
    key, k = jax.random.split(key)
    return key, k


@dataclass(frozen=True)
class PreviousActionReward:
    """[o_t, a_{t−1}, r_{t−1}] for a wrapped env: the previous action (one-hot for `Discrete`, as is for a `Box`)
    and reward beside the observation; zeros at an episode's first step (the RTRRL paper's Meta-RL input)."""

    env: FunctionalEnv

    @property
    def action_space(self) -> gym.spaces.Space:
        return self.env.action_space

    @property
    def _action_width(self) -> int:
        space = self.env.action_space
        return int(space.n) if isinstance(space, gym.spaces.Discrete) else int(np.prod(space.shape))

    @property
    def obs_size(self) -> int:
        return self.env.obs_size + self._action_width + 1

    def _encode(self, action, dtype):
        if isinstance(self.env.action_space, gym.spaces.Discrete):
            return jax.nn.one_hot(action, self._action_width, dtype=dtype)
        return jnp.reshape(action, (-1,)).astype(dtype)

    def reset(self, key):
        state, obs = self.env.reset(key)
        return state, jnp.concatenate([obs, jnp.zeros(self._action_width + 1, obs.dtype)])

    def step(self, state, action):
        state, obs, reward, terminated, truncated = self.env.step(state, action)
        extra = jnp.concatenate([self._encode(action, obs.dtype), jnp.reshape(reward, (1,)).astype(obs.dtype)])
        return state, jnp.concatenate([obs, extra]), reward, terminated, truncated


class GymAdapter(gym.Env):
    """A `FunctionalEnv` as a gymnasium environment (jitted reset and step, numpy out); see the module docstring
    for its reset keys."""

    metadata = {"render_modes": []}

    def __init__(self, env: FunctionalEnv):
        self.env = env
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (env.obs_size,), np.float32)
        self.action_space = env.action_space
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self._key, self._state = reset_chain(0), None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = reset_chain(seed)
        self._key, k = next_reset_key(self._key)
        self._state, obs = self._reset(k)
        return np.asarray(obs), {}

    def step(self, action):
        self._state, obs, reward, terminated, truncated = self._step(self._state, jnp.asarray(action))
        return np.asarray(obs), float(reward), bool(terminated), bool(truncated), {}
