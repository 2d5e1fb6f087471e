"""Tanh-squashed Gaussian policy on an arbitrary (possibly asymmetric) action box.

The actor head outputs z = (μ, s) ∈ R^{2A}; σ = min(softplus(s) + σ_min, σ_max). σ_min = 0.05 by default:
behaviour cloning drives σ to σ_min on actions that sit on the box boundary (CarRacing's brake is 0 most of
the time), and the score (u − μ)/σ² then scales RTRRL's steps by 1/σ²; with σ_min = 1e-3 even the paper's
α_A = 1e-6 moved a cloned CarRacing policy by O(1) per step. A pre-squash sample
u ~ N(μ, σ) maps to the action a = low + (high − low)(tanh(u) + 1)/2, so

    log π(a) = Σ_dims [ log N(u; μ, σ) − log(1 − tanh²u) − log((high − low)/2) ].

`u` is data when differentiating log π (the caller holds it constant); the mode is the squashed μ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass(frozen=True)
class TanhGaussian:
    """The policy's distribution family for a fixed action box."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    sigma_min: float = 0.05
    sigma_max: float = 2.0

    def __post_init__(self):
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        if low.shape != high.shape or low.ndim != 1 or not np.all(high > low):
            raise ValueError(f"action box needs 1-D low < high, got low={self.low}, high={self.high}")

    @property
    def action_size(self) -> int:
        return len(self.low)

    def _box(self, dtype):
        low, high = jnp.asarray(self.low, dtype), jnp.asarray(self.high, dtype)
        return low, (high - low) / 2.0

    def split(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(μ, σ) from the head output z ∈ R^{2A}."""
        mu, s = z[: self.action_size], z[self.action_size :]
        return mu, jnp.minimum(jax.nn.softplus(s) + self.sigma_min, self.sigma_max)

    def squash(self, u: jax.Array) -> jax.Array:
        low, half = self._box(u.dtype)
        return low + half * (jnp.tanh(u) + 1.0)

    def sample(self, key: jax.Array, z: jax.Array) -> jax.Array:
        """Pre-squash sample u ~ N(μ, σ)."""
        mu, sigma = self.split(z)
        return mu + sigma * jax.random.normal(key, mu.shape, mu.dtype)

    def log_prob(self, z: jax.Array, u: jax.Array) -> jax.Array:
        """log π(squash(u)) under the head output z, summed over action dimensions."""
        mu, sigma = self.split(z)
        _, half = self._box(z.dtype)
        gauss = -0.5 * ((u - mu) / sigma) ** 2 - jnp.log(sigma) - LOG_SQRT_2PI
        # log(1 − tanh²u) = 2 (log 2 − u − softplus(−2u)), stable for large |u|
        log_dtanh = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
        return jnp.sum(gauss - log_dtanh - jnp.log(half))

    def entropy(self, z: jax.Array) -> jax.Array:
        """Entropy of the pre-squash Gaussian, Σ (log σ + ½ log 2πe): the bonus that keeps σ from collapsing."""
        _, sigma = self.split(z)
        return jnp.sum(jnp.log(sigma) + LOG_SQRT_2PI + 0.5)

    def mode(self, z: jax.Array) -> jax.Array:
        """The evaluation action: squash(μ)."""
        mu, _ = self.split(z)
        return self.squash(mu)
