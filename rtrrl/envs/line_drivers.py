"""Scripted non-expert drivers for LineTracking demonstrations, in several styles (docs/design.md § Tasks).

Each driver steers by pure pursuit on the true line (the operator sees the line; the car's camera does
not need to), δ = atan(2 L sin α / ℓ) toward the line point ℓ ahead, with the human flaws of a style:
reaction delay (the steering decided `delay` steps ago is applied) and Ornstein–Uhlenbeck steering noise. They
steer only, like the policies: the car's speed control holds the speed (`line_tracking.SteeringOnly`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np


@dataclass
class LineDriver:
    name: str = "steady"
    lookahead: float = 0.6  # m
    delay: int = 3  # steps of reaction delay
    noise: float = 0.10  # std of the OU steering noise (normalised steering units)
    noise_time: float = 0.3  # s, correlation time of the noise
    seed: int = 0
    rng: np.random.Generator = field(init=False, repr=False)

    def reset(self, env: gym.Env | None = None):
        self.rng = np.random.default_rng(self.seed)
        self.queue = deque([np.zeros(1)] * (self.delay + 1), maxlen=self.delay + 1)
        self.steer_noise = 0.0

    def __call__(self, env: gym.Env) -> np.ndarray:
        """The steering (1,) to apply now: decided `delay` steps ago."""
        sim = env.unwrapped
        dt, car = sim.config.dt, sim.config.car
        x, y, yaw = sim.pose()
        near = sim.line.nearest((x, y), sim.near_index)
        target, _ = sim.line.at(sim.line.arc[near.index] + self.lookahead)
        alpha = np.arctan2(target[1] - y, target[0] - x) - yaw
        alpha = np.arctan2(np.sin(alpha), np.cos(alpha))
        steer = np.arctan(2.0 * car.wheelbase * np.sin(alpha) / self.lookahead) / car.max_steer
        decay = np.exp(-dt / self.noise_time)
        self.steer_noise = decay * self.steer_noise + self.noise * np.sqrt(1 - decay**2) * self.rng.normal()
        self.queue.append(np.array([np.clip(steer + self.steer_noise, -1.0, 1.0)]))
        return np.asarray(self.queue[0], np.float32)


STYLES = {
    "steady": dict(lookahead=0.6, delay=3, noise=0.10),
    "wobbly": dict(lookahead=0.45, delay=8, noise=0.25, noise_time=0.5),
    "late": dict(lookahead=0.9, delay=15, noise=0.08),
    "cautious": dict(lookahead=0.7, delay=5, noise=0.12),
}


def make_driver(style: str, seed: int = 0) -> LineDriver:
    if style not in STYLES:
        raise ValueError(f"unknown driver style {style!r}; choose from {sorted(STYLES)}")
    driver = LineDriver(name=style, seed=seed, **STYLES[style])
    driver.reset()
    return driver
