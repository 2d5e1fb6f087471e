"""Learning-rate schedules and the optimiser spec of each RTRRL network.

The agent hands over an *ascent direction* d (e.g. δ·e for TD(λ)); `Optimizer.build` turns it into the
parameter change α_t · D(clip(d)), D the identity (plain SGD, as in the paper) or Adam's normalisation, clip an
optional global-norm clip of d (the RTRRL paper's "gradient norm clip 1.0", applied before Adam as in its code).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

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
class Optimizer:
    """One network's update rule: θ ← θ + α_t · D(d) for an ascent direction d, with D the identity (plain SGD, as
    in the paper) or Adam's normalisation of d (the reference code's choice), and α_t = `schedule`."""

    schedule: Schedule
    adam: bool = False
    clip: float | None = None  # d ← d · min(1, clip/‖d‖₂) over the whole network before D (None: no clip)

    def __post_init__(self):
        if self.clip is not None and not self.clip > 0.0:
            raise ValueError(f"clip must be > 0 (or None), got {self.clip}")

    def build(self) -> optax.GradientTransformation:
        """The optax transformation d ↦ α_t·D(clip(d)) (add it with `optax.apply_updates`); its state counts the
        updates, so α_t is the schedule at the number of updates applied before this one."""
        step = optax.scale_by_schedule(self.schedule.optax())
        rule = optax.chain(optax.scale_by_adam(), step) if self.adam else step
        return rule if self.clip is None else optax.chain(optax.clip_by_global_norm(self.clip), rule)
