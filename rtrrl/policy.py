"""Tanh-squashed Gaussian policy scaled to the maximum action magnitude (the paper's policy head).

The actor head outputs z = (μ, s) ∈ R^{2A}; σ = min(softplus(s) + σ_min, σ_max). A pre-squash sample
u ~ N(μ, σ) maps to the action a = m ⊙ tanh(u), with m_d = max(|low_d|, |high_d|) of the environment's
box ("transformed by a hyperbolic tangent bijector and scaled to the maximum action magnitude"). The
policy's box [−m, m] is symmetric and the environment clips to its own box (CarRacing's gas and brake live
in [0, 1]): a pedal at rest is u = 0, an interior point, not a boundary that drags μ to −∞ in behaviour
cloning. So

    log π(a) = Σ_dims [ log N(u; μ, σ) − log(1 − tanh²u) − log m ].

`u` is data when differentiating log π (the caller holds it constant); the mode is m ⊙ tanh(μ).
σ_min = 0.05 by default: the score (u − μ)/σ² scales RTRRL's steps by 1/σ², and with σ_min = 1e-3 even the
paper's α_A = 1e-6 moved a cloned CarRacing policy by O(1) per step.

**Policy families** (docs/design.md § The agent step): the agent, the evaluation and PPO are given a family and
use only its interface, never its type: `head_size` (the size of z), `blank_sample(dtype)` (the sample before
the first step), `sample(key, z)` → u, `log_prob(z, u)` (u held constant), `entropy(z)`, `kl(z, z_ref)`,
`squash(u)` (the environment's action), `mode(z)`, `capped(σ_max)`, `diagnostics(z)` with `diagnostic_names`
(the agent's per-step metrics after its own), and `correlated_noise` (whether `sample_correlated` and
`correlated_log_prob` exist); `TanhGaussian` also has `noise(z, u)` and `reparam_log_prob(z, ε)`, the authors'
actor objective at a reparameterised sample (the agent's score "reparam"). `TanhGaussian` is the continuous
family, `Categorical` the discrete one;
`policy_for_space` picks one from a gymnasium action space.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def action_scale(low: Sequence[float], high: Sequence[float]) -> tuple[float, ...]:
    """m = max(|low|, |high|) per dimension: the magnitude the policy's tanh is scaled to."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    if low.shape != high.shape or low.ndim != 1 or not np.all(high > low):
        raise ValueError(f"action box needs 1-D low < high, got low={tuple(low)}, high={tuple(high)}")
    return tuple(float(v) for v in np.maximum(np.abs(low), np.abs(high)))


@dataclass(frozen=True)
class TanhGaussian:
    """The policy's distribution family on the symmetric box [−scale, scale]."""

    scale: tuple[float, ...]
    sigma_min: float = 0.05
    sigma_max: float = 2.0
    correlated_noise: ClassVar[bool] = True  # AR(1) exploration noise is defined (`sample_correlated`)

    def __post_init__(self):
        scale = np.asarray(self.scale, float)
        if scale.ndim != 1 or not np.all(scale > 0):
            raise ValueError(f"action scale needs 1-D positive magnitudes, got {self.scale}")
        if not 0 < self.sigma_min < self.sigma_max:
            raise ValueError(f"need 0 < sigma_min < sigma_max, got {self.sigma_min}, {self.sigma_max}")

    @classmethod
    def for_box(cls, low: Sequence[float], high: Sequence[float], **options) -> TanhGaussian:
        """The policy for an environment whose action box is [low, high]."""
        return cls(action_scale(low, high), **options)

    def capped(self, sigma_max: float | None) -> TanhGaussian:
        """The same family with σ ≤ `sigma_max` (None: unchanged): fine-tuning's behaviour policy."""
        return self if sigma_max is None else dataclasses.replace(self, sigma_max=sigma_max)

    @property
    def action_size(self) -> int:
        return len(self.scale)

    @property
    def head_size(self) -> int:
        """The size of the head output z = (μ, s)."""
        return 2 * self.action_size

    def blank_sample(self, dtype) -> jax.Array:
        """The pre-squash sample before the first step: u = 0."""
        return jnp.zeros(self.action_size, dtype)

    @property
    def diagnostic_names(self) -> tuple[str, ...]:
        return tuple(f"sigma_{i}" for i in range(self.action_size))

    def diagnostics(self, z: jax.Array) -> jax.Array:
        """σ per action dimension."""
        return self.split(z)[1]

    def split(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(μ, σ) from the head output z ∈ R^{2A}."""
        mu, s = z[: self.action_size], z[self.action_size :]
        return mu, jnp.minimum(jax.nn.softplus(s) + self.sigma_min, self.sigma_max)

    def squash(self, u: jax.Array) -> jax.Array:
        """a = m ⊙ tanh(u)."""
        return jnp.asarray(self.scale, u.dtype) * jnp.tanh(u)

    def unsquash(self, a: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """u = atanh(a / m), with a / m clipped `margin` inside (−1, 1) (host-side, for demonstrations)."""
        unit = np.asarray(a, np.float64) / np.asarray(self.scale)
        return np.arctanh(np.clip(unit, -1.0 + margin, 1.0 - margin))

    def sample(self, key: jax.Array, z: jax.Array) -> jax.Array:
        """Pre-squash sample u ~ N(μ, σ)."""
        mu, sigma = self.split(z)
        return mu + sigma * jax.random.normal(key, mu.shape, mu.dtype)

    def _correlated(self, z, z_prev, u_prev, rho):
        """Mean and std of u_t given the previous step under AR(1) noise ε_t = ρ ε_{t−1} + √(1 − ρ²) ξ_t
        (u = μ + σ ε, ξ ~ N(0, 1)): ε_{t−1} = (u_prev − μ_prev)/σ_prev, u_t ~ N(μ_t + ρ σ_t ε_{t−1}, (1 − ρ²) σ_t²).
        Each u_t is still N(μ_t, σ_t) on its own; successive samples are correlated over ≈ 1/(1 − ρ) steps."""
        mu, sigma = self.split(z)
        mu_prev, sigma_prev = self.split(z_prev)
        return mu + rho * sigma * (u_prev - mu_prev) / sigma_prev, sigma * jnp.sqrt(1.0 - rho**2)

    def sample_correlated(self, key: jax.Array, z, z_prev, u_prev, rho) -> jax.Array:
        """Pre-squash sample u_t of the AR(1) noise of `_correlated` (ρ = 0: `sample`)."""
        mean, std = self._correlated(z, z_prev, u_prev, rho)
        return mean + std * jax.random.normal(key, mean.shape, mean.dtype)

    def _squashed_density(self, u: jax.Array, mean: jax.Array, std: jax.Array) -> jax.Array:
        """log density per action dimension, (A,), of a = m ⊙ tanh(u) for u ~ N(mean, std)."""
        gauss = -0.5 * ((u - mean) / std) ** 2 - jnp.log(std) - LOG_SQRT_2PI
        # log(1 − tanh²u) = 2 (log 2 − u − softplus(−2u)), stable for large |u|
        log_dtanh = 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))
        return gauss - log_dtanh - jnp.log(jnp.asarray(self.scale, u.dtype))

    def _log_density(self, z: jax.Array, u: jax.Array) -> jax.Array:
        """log π per action dimension, (A,)."""
        return self._squashed_density(u, *self.split(z))

    def correlated_log_prob(self, z, u, z_prev, u_prev, rho) -> jax.Array:
        """log π(squash(u_t) | h_t, previous step) under the AR(1) noise of `_correlated`, summed over action
        dimensions; a function of both head outputs z_t and z_{t−1} (ρ = 0: `log_prob`, constant in z_{t−1})."""
        return jnp.sum(self._squashed_density(u, *self._correlated(z, z_prev, u_prev, rho)))

    def log_prob(self, z: jax.Array, u: jax.Array) -> jax.Array:
        """log π(squash(u)) under the head output z, summed over action dimensions."""
        return jnp.sum(self._log_density(z, u))

    def noise(self, z: jax.Array, u: jax.Array) -> jax.Array:
        """ε = (u − μ)/σ: the standard-normal noise that made the pre-squash sample u = μ + σε (AR(1) noise: the
        marginal one, each u_t being N(μ_t, σ_t) on its own)."""
        mu, sigma = self.split(z)
        return (u - mu) / sigma

    def reparam_log_prob(self, z: jax.Array, eps: jax.Array) -> jax.Array:
        """log π at the reparameterised sample u = μ(z) + σ(z)·ε, ε held fixed: the authors' actor objective
        (FranzKnut/RTRRL-AAAI25 differentiates `dist.log_prob(dist.sample(key))`). Summed over action dimensions,

            Σ [ −ε²/2 − log σ − log √2π − log(1 − tanh² u) − log m ],

        so ∂/∂μ = 2·tanh(u) and ∂/∂σ = −1/σ + 2·tanh(u)·ε: not the score of the sample taken (that is `log_prob`
        with u held constant, zero in expectation), but a bounded push of |μ| outward (inward when the TD error is
        negative) and of σ. Under AR(1) noise the conditional density's residual ξ_t = (ε_t − ρε_{t−1})/√(1 − ρ²)
        is fixed too, so the same expression holds with the marginal ε_t (its constant −½ log(1 − ρ²) aside)."""
        mu, sigma = self.split(z)
        return jnp.sum(self._squashed_density(mu + sigma * eps, mu, sigma))

    def censored_log_prob(self, z: jax.Array, u: jax.Array, censored: jax.Array) -> jax.Array:
        """Log-likelihood of a demonstrated action whose dimensions `censored` (bool, (A,)) the environment
        clipped at its lower bound: there the datum is the event u_d ≤ u_d (u holds the bound's pre-squash
        value), log Φ((u_d − μ_d)/σ_d), a Tobit likelihood; elsewhere the density of `log_prob`."""
        mu, sigma = self.split(z)
        below = jax.scipy.stats.norm.logcdf((u - mu) / sigma)
        return jnp.sum(jnp.where(censored, below, self._log_density(z, u)))

    def entropy(self, z: jax.Array) -> jax.Array:
        """Entropy of the pre-squash Gaussian, Σ (log σ + ½ log 2πe): the bonus that keeps σ from collapsing."""
        _, sigma = self.split(z)
        return jnp.sum(jnp.log(sigma) + LOG_SQRT_2PI + 0.5)

    def kl(self, z: jax.Array, z_ref: jax.Array) -> jax.Array:
        """KL(π_z ‖ π_z_ref) = Σ_dims [log(σ_ref/σ) + (σ² + (μ − μ_ref)²) / (2σ_ref²) − ½]: the pre-squash
        Gaussians' KL, which is that of the squashed policies (the squash is a bijection)."""
        mu, sigma = self.split(z)
        mu_ref, sigma_ref = self.split(z_ref)
        return jnp.sum(jnp.log(sigma_ref / sigma) + (sigma**2 + (mu - mu_ref) ** 2) / (2.0 * sigma_ref**2) - 0.5)

    def mode(self, z: jax.Array) -> jax.Array:
        """The evaluation action: m ⊙ tanh(μ)."""
        mu, _ = self.split(z)
        return self.squash(mu)


@dataclass(frozen=True)
class Categorical:
    """π(a | z) = softmax(z)_a over `n` discrete actions a ∈ {0, …, n − 1}; z ∈ R^n are the logits and the
    sample u is the action index itself (int32), so `squash` is the identity. With u held constant,

        log π(u | z) = z_u − logsumexp(z),   ∂ log π/∂z = onehot(u) − softmax(z),

    the score the agent's traces carry (tests/test_categorical.py against BPTT)."""

    n: int
    correlated_noise: ClassVar[bool] = False

    def __post_init__(self):
        if not (isinstance(self.n, int) and self.n >= 2):
            raise ValueError(f"a categorical policy needs n ≥ 2 actions, got {self.n!r}")

    def capped(self, sigma_max: float | None) -> Categorical:
        """No σ to cap: `sigma_max` must be None."""
        if sigma_max is not None:
            raise ValueError(f"sigma_max ({sigma_max}) caps a Gaussian's σ; a categorical policy has none")
        return self

    @property
    def head_size(self) -> int:
        return self.n

    def blank_sample(self, dtype=None) -> jax.Array:
        """Action 0 (`dtype` is ignored: the sample is an index)."""
        return jnp.zeros((), jnp.int32)

    @property
    def diagnostic_names(self) -> tuple[str, ...]:
        return tuple(f"prob_{i}" for i in range(self.n))

    def diagnostics(self, z: jax.Array) -> jax.Array:
        """The action probabilities softmax(z)."""
        return jax.nn.softmax(z)

    def log_probs(self, z: jax.Array) -> jax.Array:
        return jax.nn.log_softmax(z)

    def sample(self, key: jax.Array, z: jax.Array) -> jax.Array:
        return jax.random.categorical(key, z).astype(jnp.int32)

    def log_prob(self, z: jax.Array, u: jax.Array) -> jax.Array:
        return jnp.take(self.log_probs(z), u)

    def entropy(self, z: jax.Array) -> jax.Array:
        logp = self.log_probs(z)
        return -jnp.sum(jnp.exp(logp) * logp)

    def kl(self, z: jax.Array, z_ref: jax.Array) -> jax.Array:
        """KL(π_z ‖ π_z_ref) = Σ_a π_z(a) (log π_z(a) − log π_z_ref(a))."""
        logp, logq = self.log_probs(z), self.log_probs(z_ref)
        return jnp.sum(jnp.exp(logp) * (logp - logq))

    def squash(self, u: jax.Array) -> jax.Array:
        """The environment's action: the index u itself."""
        return u

    def mode(self, z: jax.Array) -> jax.Array:
        return jnp.argmax(z).astype(jnp.int32)


def policy_for_space(space) -> TanhGaussian | Categorical:
    """The policy family for a gymnasium action space: a `Categorical` over a `Discrete(n)` (start 0), a
    `TanhGaussian` on a 1-D `Box`."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Discrete):
        if int(space.start) != 0:
            raise ValueError(f"a categorical policy acts 0 … n − 1; the space starts at {space.start}")
        return Categorical(int(space.n))
    if isinstance(space, gym.spaces.Box):
        return TanhGaussian.for_box(space.low, space.high)
    raise TypeError(f"no policy family for the action space {space}")
