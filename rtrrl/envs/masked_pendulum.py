"""Pendulum-v1 with the angular velocity hidden, and a deliberately weak scripted swinger.

The agent sees only (cos θ, sin θ), so a policy must infer the velocity from its memory. The scripted
controller (which reads the true state) is a timid energy-shaping swinger,

    u = k ω (E* − E),   E = ½ ω² + 15 (cos θ − 1)   (E = 0 upright at rest, −30 hanging at rest),

with a target energy E* below the upright one plus Gaussian torque noise: it swings steadily but never
reaches the top. Its return improves smoothly as the swing grows (E* = −20: ≈ −1300 over 200 steps;
E* = 0: ≈ −850), so it leaves a fine-tuner a measurable, gradual way up.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class MaskVelocity(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def observation(self, obs):
        return np.asarray(obs[:2], np.float32)


def masked_pendulum(**kwargs) -> gym.Env:
    return MaskVelocity(gym.make("Pendulum-v1", **kwargs))


class TimidSwinger:
    """u = k ω (E* − E) + noise, clipped to the torque limit; acts on the true state of `env`."""

    def __init__(self, k: float = 0.1, target_energy: float = -20.0, noise: float = 0.3, seed: int = 0):
        self.k, self.target_energy, self.noise = k, target_energy, noise
        self.rng = np.random.default_rng(seed)

    def __call__(self, env: gym.Env) -> np.ndarray:
        theta, omega = env.unwrapped.state
        energy = 0.5 * omega**2 + 15.0 * (np.cos(theta) - 1.0)  # (3g/2l)(cos θ − 1), g = 10, l = 1
        torque = self.k * omega * (self.target_energy - energy) + self.noise * self.rng.normal()
        return np.array([np.clip(torque, -2.0, 2.0)], np.float32)


def demonstrations(env: gym.Env, controller, seeds) -> list[tuple[np.ndarray, np.ndarray]]:
    """One episode per reset seed: [(observations (T, 2), actions (T, 1)), ...]."""
    episodes = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        observations, actions, done = [], [], False
        while not done:
            action = controller(env)
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        episodes.append((np.asarray(observations, np.float32), np.asarray(actions, np.float32)))
    return episodes
