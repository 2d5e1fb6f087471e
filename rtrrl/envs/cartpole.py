"""CartPole-v1 as a jittable `FunctionalEnv` (rtrrl/envs/functional.py), optionally with the velocities masked.

The dynamics, constants, start distribution, termination and reward are gymnasium's CartPole-v1 (classic
Euler integration; tests/test_jax_envs.py checks ours against gymnasium step by step):

    s = (x, ẋ, θ, θ̇) ~ U(−0.05, 0.05)⁴ at reset;  F = +10 for action 1, −10 for action 0;
    t' = (F + m_p l θ̇² sin θ)/M,   θ̈ = (g sin θ − cos θ · t') / (l (4/3 − m_p cos²θ / M)),   ẍ = t' − m_p l θ̈ cos θ / M
    x ← x + τ ẋ,  ẋ ← ẋ + τ ẍ,  θ ← θ + τ θ̇,  θ̇ ← θ̇ + τ θ̈            (τ = 0.02, g = 9.8, M = 1.1, m_p l = 0.05)

reward 1 every step (the terminating one included), terminated when |x| > 2.4 or |θ| > 12°, truncated at 500
steps. `positions_only` observes (x, θ) only: the RTRRL paper's "CartPole-pos" (its code masks the gymnax
observation to indices 0 and 2), which no memoryless policy balances for long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp

GRAVITY, MASS_CART, MASS_POLE, LENGTH, FORCE, TAU = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02
TOTAL_MASS = MASS_CART + MASS_POLE
POLEMASS_LENGTH = MASS_POLE * LENGTH
THETA_LIMIT = 12 * 2 * math.pi / 360
X_LIMIT = 2.4
POSITIONS = (0, 2)  # x and θ in (x, ẋ, θ, θ̇)


class CartPoleState(NamedTuple):
    physics: jax.Array  # (x, ẋ, θ, θ̇)
    t: jax.Array  # int32: steps taken in this episode


@dataclass(frozen=True)
class CartPole:
    positions_only: bool = True
    max_steps: int = 500
    dtype: str = "float32"  # float64 (under jax.enable_x64) reproduces gymnasium's own float64 state

    action_space = gym.spaces.Discrete(2)

    @property
    def obs_size(self) -> int:
        return len(POSITIONS) if self.positions_only else 4

    def observe(self, physics: jax.Array) -> jax.Array:
        obs = physics.astype(jnp.float32)
        return obs[jnp.array(POSITIONS)] if self.positions_only else obs

    def reset(self, key):
        physics = jax.random.uniform(key, (4,), jnp.dtype(self.dtype), -0.05, 0.05)
        return CartPoleState(physics, jnp.zeros((), jnp.int32)), self.observe(physics)

    @staticmethod
    def dynamics(physics: jax.Array, action: jax.Array) -> jax.Array:
        """One Euler step of the state under action 0 (push left) or 1 (push right)."""
        x, x_dot, theta, theta_dot = physics
        force = jnp.where(action == 1, FORCE, -FORCE).astype(physics.dtype)
        cos, sin = jnp.cos(theta), jnp.sin(theta)
        temp = (force + POLEMASS_LENGTH * theta_dot**2 * sin) / TOTAL_MASS
        theta_acc = (GRAVITY * sin - cos * temp) / (LENGTH * (4.0 / 3.0 - MASS_POLE * cos**2 / TOTAL_MASS))
        x_acc = temp - POLEMASS_LENGTH * theta_acc * cos / TOTAL_MASS
        return jnp.stack([x + TAU * x_dot, x_dot + TAU * x_acc, theta + TAU * theta_dot, theta_dot + TAU * theta_acc])

    def step(self, state: CartPoleState, action):
        physics = self.dynamics(state.physics, action)
        x, theta = physics[0], physics[2]
        terminated = (jnp.abs(x) > X_LIMIT) | (jnp.abs(theta) > THETA_LIMIT)
        t = state.t + 1
        reward = jnp.ones((), jnp.float32)
        return CartPoleState(physics, t), self.observe(physics), reward, terminated, t >= self.max_steps
