"""Learning-rate schedules and the parameter update rule of the RTRRL agent.

The agent hands over an *ascent direction* d (e.g. δ·e for TD(λ)). The update is θ ← θ + α_t · D(d) with
D the identity (plain SGD, as in the paper) or Adam's normalisation of the ascent direction (the
reference code's choice), after optional global-norm clipping of d.

With a `bound` κ (SGD only) the step size is overshooting-bounded as in stream AC(λ) (Elsayed, Vasan and
Mahmood 2024, "Streaming deep reinforcement learning finally works"): α_t ← α_t / max(α_t·κ·size, 1) with
size = max(|δ|, 1)·‖e‖₁, which the agent hands over. A step then changes a linear prediction by at most
about |δ|/κ, whatever the scale of the features.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import optax

Decay = Literal["constant", "linear", "cosine", "exponential"]


@dataclass(frozen=True)
class Schedule:
    """α_t: 0 for `delay_steps` (e.g. the critic learns first), a linear warmup from 0 over `warmup_steps`,
    then a decay over `decay_steps`.

    linear/cosine decay to `final_fraction`·lr at `decay_steps` after warmup; exponential multiplies by
    `final_fraction` every `decay_steps`.
    """

    lr: float
    warmup_steps: int = 0
    decay: Decay = "constant"
    decay_steps: int = 10_000
    final_fraction: float = 0.1
    delay_steps: int = 0

    def __post_init__(self):
        if not self.lr >= 0:
            raise ValueError(f"learning rate must be ≥ 0, got {self.lr}")
        if self.warmup_steps < 0 or self.delay_steps < 0 or self.decay_steps <= 0:
            raise ValueError("warmup_steps and delay_steps must be ≥ 0 and decay_steps > 0")
        if self.decay not in ("constant", "linear", "cosine", "exponential"):
            raise ValueError(f"unknown decay {self.decay!r}")
        if not 0.0 <= self.final_fraction <= 1.0:
            raise ValueError(f"final_fraction must be in [0, 1], got {self.final_fraction}")

    def optax(self) -> optax.Schedule:
        lr, end = self.lr, self.lr * self.final_fraction
        decays = {
            "constant": optax.constant_schedule(lr),
            "linear": optax.linear_schedule(lr, end, self.decay_steps),
            "cosine": optax.cosine_decay_schedule(lr, self.decay_steps, alpha=self.final_fraction),
            "exponential": optax.exponential_decay(lr, self.decay_steps, self.final_fraction),
        }
        schedule = decays[self.decay]
        if self.warmup_steps > 0:
            warmup = optax.linear_schedule(0.0, lr, self.warmup_steps)
            schedule = optax.join_schedules([warmup, schedule], [self.warmup_steps])
        if self.delay_steps > 0:
            schedule = optax.join_schedules([optax.constant_schedule(0.0), schedule], [self.delay_steps])
        return schedule


@dataclass(frozen=True)
class UpdateRule:
    """θ ← θ + α_t · D(clip(d)); `init` gives the rule's state, `apply` one update."""

    schedule: Schedule
    adam: bool = False
    clip_norm: float | None = None
    bound: float | None = None  # κ of the overshooting bound (SGD only)
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8

    def __post_init__(self):
        if self.bound is not None and (self.adam or not self.bound > 0):
            raise ValueError(f"the step bound κ must be > 0 and applies to SGD only, got κ={self.bound}, adam={self.adam}")

    def _transform(self) -> optax.GradientTransformation:
        parts = [optax.clip_by_global_norm(self.clip_norm)] if self.clip_norm else []
        if self.adam:
            parts.append(optax.scale_by_adam(self.b1, self.b2, self.eps))
        return optax.chain(*parts) if parts else optax.identity()

    def init(self, params):
        return self._transform().init(params)

    def apply(self, params, direction, opt_state, step: jax.Array, size: jax.Array | None = None):
        """Returns (new params, new rule state, the step size taken); `size` = max(|δ|, 1)·‖e‖₁ for the bound."""
        scaled, opt_state = self._transform().update(direction, opt_state, params)
        lr = self.schedule.optax()(step)
        if self.bound is not None:
            lr = lr / jnp.maximum(lr * self.bound * size, 1.0)
        params = jax.tree.map(lambda p, d: p + (lr * d).astype(p.dtype), params, scaled)
        return params, opt_state, jnp.asarray(lr)
