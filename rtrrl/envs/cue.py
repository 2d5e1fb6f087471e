"""CueRecall: a partially observable control task that a memoryless policy cannot solve.

At t = 0 the observation shows a cue c ∈ {−1, +1} (obs = [c, 1]); afterwards obs = [0, 0]. At every step
the reward is −(a_t − c)², with a ∈ [−1, 1], for `length` steps. A memoryless policy sees nothing after
t = 0 and earns at best −1 per step there (a = 0); a policy that remembers c earns 0.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class CueRecall(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, length: int = 8):
        self.length = length
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._t, self._cue = 0, 1.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        self._cue = float(self.np_random.choice([-1.0, 1.0]))
        return np.array([self._cue, 1.0], np.float32), {"cue": self._cue}

    def step(self, action):
        reward = -float((float(np.asarray(action).reshape(-1)[0]) - self._cue) ** 2)
        self._t += 1
        truncated = self._t >= self.length
        return np.zeros(2, np.float32), reward, False, truncated, {"cue": self._cue}

    #: Best expected return of a policy without memory: a = c at t = 0, a = 0 afterwards.
    def memoryless_optimum(self) -> float:
        return -(self.length - 1.0)
