"""bsuite's MemoryChain (Osband et al. 2020, `bsuite/environments/memory_chain.py`) as a jittable
`FunctionalEnv` (rtrrl/envs/functional.py), written from its definition; gymnax's port, which the RTRRL paper
ran, defines the same episode.

Memory length L, `num_bits` context bits c ∈ {0, 1}^B drawn at reset with a query q ∈ {0, …, B − 1}. The
observation at episode time τ is

    obs(τ) = [1 − τ/L,  q if τ = L − 1 else 0,  2c − 1 if τ = 0 else 0]

The reset shows obs(0). Each step returns the observation of the time *before* it advances (bsuite's
order: `_get_observation()`, then `timestep += 1`), so the context is seen twice, at reset and after the first
action, and the query right before the last action. An episode takes L + 1 actions: the first L earn 0, the
last earns +1 if it equals c_q and −1 otherwise, and terminates the episode. The optimal return is 1; a
policy without memory earns 0 in expectation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp


class MemoryChainState(NamedTuple):
    context: jax.Array  # int32 (num_bits,)
    query: jax.Array  # int32
    time: jax.Array  # int32: τ, the actions taken so far


@dataclass(frozen=True)
class MemoryChain:
    memory_length: int = 4
    num_bits: int = 1

    action_space = gym.spaces.Discrete(2)

    def __post_init__(self):
        if self.memory_length < 1 or self.num_bits < 1:
            raise ValueError(f"need memory_length ≥ 1 and num_bits ≥ 1, got {self.memory_length}, {self.num_bits}")

    @property
    def obs_size(self) -> int:
        return self.num_bits + 2

    def observe(self, state: MemoryChainState) -> jax.Array:
        L, tau = self.memory_length, state.time
        remaining = (1.0 - tau / L).astype(jnp.float32)
        query = jnp.where(tau == L - 1, state.query, 0).astype(jnp.float32)
        context = jnp.where(tau == 0, 2 * state.context - 1, 0).astype(jnp.float32)
        return jnp.concatenate([jnp.stack([remaining, query]), context])

    def reset(self, key):
        k_context, k_query = jax.random.split(key)
        context = jax.random.bernoulli(k_context, 0.5, (self.num_bits,)).astype(jnp.int32)
        query = jax.random.randint(k_query, (), 0, self.num_bits).astype(jnp.int32)
        state = MemoryChainState(context, query, jnp.zeros((), jnp.int32))
        return state, self.observe(state)

    def step(self, state: MemoryChainState, action):
        obs = self.observe(state)  # the time before this step: bsuite's order
        last = state.time == self.memory_length
        correct = jnp.asarray(action).astype(jnp.int32) == state.context[state.query]
        reward = jnp.where(last, jnp.where(correct, 1.0, -1.0), 0.0).astype(jnp.float32)
        state = state._replace(time=state.time + 1)
        return state, obs, reward, last, jnp.zeros((), bool)
