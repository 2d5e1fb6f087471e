"""The host loop over environment episodes (`run_episodes`), shared by evaluation, RTRRL and PPO rollouts, and the
online RTRRL loop on it: one jitted agent update per environment step (`run_online`).

A `Driver` chooses the actions: `begin(obs)` gives an episode's first action; `step(obs, r, term, trunc,
obs_start)` takes the transition into `obs` and returns (the next action, the step's metrics or None).
`obs_start` is the next episode's first observation when the episode ended and the loop reset the
environment, else None; at an episode end the next action is None (the loop calls `begin(obs_start)` after
`end()`), or, for a driver that restarts itself in its step (RTRRL, in the same jitted call), the next
episode's first action. `end()` returns the driver's additions to the episode's summary. `resume(obs)` gives the
first action of a run resumed from a checkpoint taken at an episode's end, with the environment restored to the
next episode's start `obs` (RTRRL: the action its last step sampled there; PPO: `begin(obs)`). Per step the host
does only what it must: hand the action to the environment and the observation back (RTRRL: one
host-to-device copy in the observation's own dtype, uint8 event frames 16 KiB, not 64; the compiled step
converts, the encoder's `prepare`), and time both sides.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from rtrrl.agent import CompiledAgent
from rtrrl.flat import Buffers


class Driver(Protocol):
    metric_names: tuple[str, ...]  # of the per-step metrics `step` returns (empty: none)
    gamma: float  # of the episode's discounted return

    def begin(self, obs): ...

    def step(self, obs, reward: float, terminated: bool, truncated: bool, obs_start): ...

    def end(self) -> dict: ...

    def resume(self, obs): ...


def _numeric(value) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer, bool))


@dataclass
class EpisodeLog:
    """What one episode produced: returns (the env's and any shaped ones), the sums of the info values
    `summed_info` (None: of every numeric one) and, with per-step metrics, their summaries: the mean of every metric in
    `metric_names`, the mean |δ|, and the critic's calibration at the episode's start: v̂ there
    (`first_value`) against the discounted return Σ_t γ^t r_t that followed (`discounted_return`, with
    `gamma`; cut at the episode's end)."""

    metric_names: tuple[str, ...] = ()
    gamma: float = 1.0
    steps: int = 0
    ret: float = 0.0
    info_sums: dict = field(default_factory=dict)
    metric_sums: np.ndarray | None = None
    td_abs_sum: float = 0.0
    first_value: float | None = None
    discounted_return: float = 0.0
    agent_seconds: float = 0.0
    env_seconds: float = 0.0
    trace: list = field(default_factory=list)
    finished: bool | None = None

    def add(self, reward: float, info: dict, summed_info: tuple[str, ...] | None, metrics: np.ndarray | None = None):
        """One step; `metrics` are the driver's (`metric_names`), if any."""
        self.discounted_return += self.gamma**self.steps * reward
        self.steps += 1
        self.ret += reward
        if metrics is not None:
            base = np.zeros(len(metrics)) if self.metric_sums is None else self.metric_sums  # float64 sums
            self.metric_sums = base + metrics
            named = dict(zip(self.metric_names, metrics))
            self.td_abs_sum += abs(float(named["td_error"]))
            if self.first_value is None:
                self.first_value = float(named["value"])
        summed = [k for k, v in info.items() if _numeric(v)] if summed_info is None else summed_info
        for k in summed:
            if k in info:
                self.info_sums[k] = self.info_sums.get(k, 0.0) + float(info[k])
        if "lap_finished" in info:
            self.finished = bool(info["lap_finished"])

    def summary(self) -> dict:
        n = max(self.steps, 1)
        means = {} if self.metric_sums is None else {
            **{f"mean_{k}": v / n for k, v in zip(self.metric_names, self.metric_sums, strict=True)},
            "mean_abs_td_error": self.td_abs_sum / n,
            "first_value": self.first_value, "discounted_return": self.discounted_return,
        }
        return {
            "return": self.ret, "steps": self.steps, "lap_finished": bool(self.finished), **self.info_sums, **means,
            "agent_seconds": self.agent_seconds, "env_seconds": self.env_seconds,
        }


def run_episodes(
    env,
    driver: Driver,
    reset_seed: Callable[[int], int | None],
    *,
    episodes: int | None = None,
    steps: int | None = None,
    reset_after_last: bool = True,
    summed_info: tuple[str, ...] | None = (),
    record: Callable | None = None,
    on_episode: Callable[[int, dict, EpisodeLog], None] | None = None,
    start=None,
) -> list[dict]:
    """Drive `episodes` episodes, or `steps` environment steps (the unfinished episode is not summarised);
    returns the summary of each finished episode.

    Episode i starts from `env.reset(seed=reset_seed(i))`; with `reset_after_last` the environment is reset
    after the last episode too (for a driver whose last step restarts at the next start). `record(env, info)`
    is stored per step in the episode's trace; `on_episode(index, summary, log)` is called at each episode
    end, after the driver's `end()`, with the episode's `EpisodeLog` (its trace, its info sums). `start` (the
    first episode's first action, for an environment that the caller has put at that episode's start) replaces
    the first reset and `driver.begin`: a resumed run goes on exactly where its checkpoint stopped.
    """
    if (steps is None) == (episodes is None):
        raise ValueError("give exactly one of steps or episodes")
    if start is None:
        obs, _ = env.reset(seed=reset_seed(0))
        action = driver.begin(obs)
    else:
        action = start
    new_log = lambda: EpisodeLog(driver.metric_names, driver.gamma)
    logs, current, t = [], new_log(), 0
    while (steps is None or t < steps) and (episodes is None or len(logs) < episodes):
        t0 = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(np.asarray(action))
        if record is not None:
            current.trace.append(record(env, info))
        done = terminated or truncated
        last = episodes is not None and len(logs) + 1 == episodes
        obs_start = env.reset(seed=reset_seed(len(logs) + 1))[0] if done and (reset_after_last or not last) else None
        t1 = time.perf_counter()
        learned = float(reward) + info.get("reward_shaping", 0.0)  # the learner's reward; the log keeps the env's
        action, metrics = driver.step(obs, learned, terminated, truncated, obs_start)
        current.agent_seconds += time.perf_counter() - t1
        current.env_seconds += t1 - t0
        current.add(float(reward), info, summed_info, metrics)
        t += 1
        if done:
            t2 = time.perf_counter()
            extra = driver.end()
            current.agent_seconds += time.perf_counter() - t2
            logs.append(current.summary() | extra)
            if on_episode is not None:
                on_episode(len(logs) - 1, logs[-1], current)
            current = new_log()
            if action is None and obs_start is not None and not last:
                action = driver.begin(obs_start)
    return logs


class OnlineLearner:
    """The RTRRL agent as a `Driver`: it learns from every transition, and its step restarts both networks at
    the next episode's first observation."""

    def __init__(self, agent: CompiledAgent, buffers: Buffers):
        self.agent, self.buffers = agent, buffers
        self.metric_names, self.gamma = agent.agent.metric_names, agent.agent.config.gamma

    @property
    def actor(self):
        return self.agent.unpack(self.buffers).actor

    def begin(self, obs):
        self.buffers, action = self.agent.begin(self.buffers, np.asarray(obs))
        return action

    def step(self, obs, reward, terminated, truncated, obs_start):
        # numpy in: the jitted step takes host arrays on its C++ path; jnp constructors would each dispatch
        # (measured 0.2 ms of a 0.5 ms step)
        obs_next = np.asarray(obs)
        obs_start = obs_next if obs_start is None else np.asarray(obs_start)
        self.buffers, action, metrics = self.agent.step(
            self.buffers, obs_next, np.float32(reward), np.bool_(terminated), np.bool_(truncated), obs_start
        )
        return action, np.asarray(metrics)  # waits for the step: the next action is ready too

    def end(self) -> dict:
        return {}

    def resume(self, obs):
        """The first action after a checkpoint taken at an episode's end: the step that ended the episode already
        restarted both networks at the next episode's first observation `obs` and sampled its action, so
        observing `obs` again (`begin`) would draw another sample."""
        return self.agent.action(self.buffers)


def run_online(
    env,
    agent: CompiledAgent,
    buffers: Buffers,
    *,
    steps: int | None = None,
    episodes: int | None = None,
    seed: int = 0,
    reset_seed: int | None = None,
    summed_info: tuple[str, ...] = (),
    record: Callable | None = None,
    on_episode: Callable[[int, dict, list, Buffers], None] | None = None,
) -> tuple[Buffers, list[dict]]:
    """Fine-tune online for `steps` env steps or `episodes` episodes; returns (buffers, per-episode summaries).

    The first episode starts with `env.reset(seed=seed)` (`reset_seed` when set), every later one with
    `env.reset(seed=reset_seed)` (a fixed track when set, else the environment's own sequence).
    `on_episode(index, summary, trace, buffers)` is called at each episode end.
    """
    learner = OnlineLearner(agent, buffers)
    first = seed if reset_seed is None else reset_seed
    done = None if on_episode is None else (lambda i, summary, log: on_episode(i, summary, log.trace, learner.buffers))
    logs = run_episodes(env, learner, lambda i: first if i == 0 else reset_seed, episodes=episodes, steps=steps,
                        summed_info=summed_info, record=record, on_episode=done)
    return learner.buffers, logs
