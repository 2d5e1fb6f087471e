"""The online RTRRL loop: one jitted agent update per environment step.

The loop is environment-agnostic: `encode` maps a raw observation to the agent's input (identity for
vector tasks; a frozen CNN for pixels). Per step the host does only what it must: hand the action to
the environment and the next observation back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import jax.numpy as jnp
import numpy as np

from rtrrl.agent import STEP_METRICS, CompiledAgent
from rtrrl.flat import Buffers


@dataclass
class EpisodeLog:
    """What one episode produced: returns (the env's and any shaped ones) and metric summaries."""

    steps: int = 0
    ret: float = 0.0
    info_sums: dict = field(default_factory=dict)
    metric_sums: np.ndarray = field(default_factory=lambda: np.zeros(len(STEP_METRICS)))

    def add(self, reward: float, metrics: np.ndarray, info: dict, summed_info: tuple[str, ...]):
        self.steps += 1
        self.ret += reward
        self.metric_sums += metrics
        for k in summed_info:
            if k in info:
                self.info_sums[k] = self.info_sums.get(k, 0.0) + float(info[k])

    def summary(self) -> dict:
        means = {f"mean_{k}": v / max(self.steps, 1) for k, v in zip(STEP_METRICS, self.metric_sums)}
        return {"return": self.ret, "steps": self.steps, **self.info_sums, **means}


def run_online(
    env,
    agent: CompiledAgent,
    buffers: Buffers,
    *,
    steps: int | None = None,
    episodes: int | None = None,
    seed: int = 0,
    encode: Callable = lambda o: jnp.asarray(o, jnp.float32),
    summed_info: tuple[str, ...] = (),
    on_episode: Callable[[int, dict, Buffers], None] | None = None,
) -> tuple[Buffers, list[dict]]:
    """Fine-tune online for `steps` env steps or `episodes` episodes; returns (buffers, per-episode logs)."""
    if (steps is None) == (episodes is None):
        raise ValueError("give exactly one of steps or episodes")
    obs, _ = env.reset(seed=seed)
    x = encode(obs)
    buffers, action = agent.begin(buffers, x)
    logs, current, t = [], EpisodeLog(), 0
    while (steps is None or t < steps) and (episodes is None or len(logs) < episodes):
        obs, reward, terminated, truncated, info = env.step(np.asarray(action))
        x_next = encode(obs)
        x_start = x_next
        if terminated or truncated:
            obs, _ = env.reset()
            x_start = encode(obs)
        buffers, action, metrics = agent.step(
            buffers, x_next, jnp.float32(reward), jnp.bool_(terminated), jnp.bool_(truncated), x_start
        )
        current.add(float(reward), np.asarray(metrics), info, summed_info)
        t += 1
        if terminated or truncated:
            logs.append(current.summary())
            if on_episode is not None:
                on_episode(len(logs) - 1, logs[-1], buffers)
            current = EpisodeLog()
    return buffers, logs
