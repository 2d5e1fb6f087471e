"""Pendulum-v1 with the angular velocity hidden, and a deliberately weak scripted controller.

The agent sees only (cos θ, sin θ), so a policy must infer the velocity from its memory. The scripted
controller (which reads the true state) pumps energy to swing up and balances with low PD gains, a
reaction delay and noisy torque: it finishes most swing-ups but wastes effort, a weak demonstrator.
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


class WeakController:
    """Energy-pumping swing-up + weak PD balance, acting on the state `delay` steps old, with torque noise."""

    def __init__(self, kp=5.0, kd=0.6, pump=0.8, delay=2, noise=0.6, seed=0):
        self.kp, self.kd, self.pump, self.delay, self.noise = kp, kd, pump, delay, noise
        self.rng = np.random.default_rng(seed)
        self.history: list[np.ndarray] = []

    def reset(self):
        self.history = []

    def __call__(self, env: gym.Env) -> np.ndarray:
        theta, omega = env.unwrapped.state
        self.history.append(np.array([theta, omega]))
        theta, omega = self.history[max(0, len(self.history) - 1 - self.delay)]
        angle = (theta + np.pi) % (2 * np.pi) - np.pi  # 0 = upright
        if np.cos(angle) > 0.85:
            torque = -(self.kp * angle + self.kd * omega)
        else:
            energy = 0.5 * omega**2 + 15.0 * (np.cos(angle) - 1.0)  # (3g/2l)(cos θ − 1) with g = 10, l = 1
            torque = -self.pump * np.sign(omega * energy if abs(omega) > 1e-3 else 1.0)
        torque += self.noise * self.rng.normal()
        return np.array([np.clip(torque, -2.0, 2.0)], np.float32)
