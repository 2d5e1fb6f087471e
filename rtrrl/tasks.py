"""The two driving tasks, CarRacing and LineTracking: everything in which they differ, so that the stages, the
commands and the report have one code path (docs/design.md § Tasks).

`TASKS[name]` is a `Task`: the environment's action box (the policy acts on the symmetric box of the same
magnitude, `action_scale`, and the environment clips), the scale of integer observations, demonstrations
(record and load), the environment built from params, the evaluation episodes and their summaries, the
per-step trajectory record and per-lap summary, the params keys of its settings (`keys`), its stages, where
its outputs live (`Outputs`) and how the report names things (`Labels`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rtrrl import recording
from rtrrl.data import carracing_demos, mmdvs
from rtrrl.envs import carracing, line_tracking
from rtrrl.envs.line_tracking import LineTrackingConfig, SunConfig
from rtrrl.logs.writer import McapRecorder
from rtrrl.outputs import CARRACING_OUTPUTS, LINETRACKING_OUTPUTS, Outputs
from rtrrl.policy import action_scale

if TYPE_CHECKING:
    from rtrrl.config import Params

#: LineTracking's closed-loop model selection during pretraining: laps on a layout that is not params' (evaluation
#: and fine-tuning's).
SELECT_LAYOUT, SELECT_LAPS = "squircle", 2


@dataclass(frozen=True)
class Labels:
    """How the report and the command lines name the task's things."""

    title: str
    episodes: str  # what one evaluation episode is: "tracks" or "laps"
    eval_return: str  # the evaluation return's axis label
    off_trace: str  # what a trajectory's red points mark
    shift_unit: str  # of the steering offset δ_s

    def shift(self, delta: float) -> str:
        return f"δ_s = {delta}{self.shift_unit}"


@dataclass(frozen=True)
class Task:
    name: str
    action_names: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    obs_max: float  # integer observations are divided by this
    load_demos: Callable[[Path], list[tuple[np.ndarray, np.ndarray]]]
    record_demos: Callable  # (params, out, **options) -> [summary row per episode]
    demo_options: tuple[str, ...]  # the options `record_demos` takes
    demo_metrics: tuple[str, ...]  # the numbers of a demonstration's summary row that go to MLflow
    make_env: Callable  # (params, *, shift=(δ_s, N_s) or None, sun=False, log=None, run=None, learner=False) -> env
    selection: Callable  # params -> (env, seeds): pretraining's closed-loop model selection episodes
    eval_seeds: Callable  # (params, seed) -> the reset seed of each evaluation episode (None: go on)
    # (params, seed) -> (lap -> its reset seed), or None: the first lap from the run's seed, then go on
    finetune_track: Callable
    evaluates_every_lap: Callable  # params -> whether fine-tuning evaluates the mode after every lap
    record: Callable  # (env, info) -> tuple of floats per step
    summed_info: tuple[str, ...]
    summarise_trace: Callable  # (T, columns) rows of `record` -> {name: float} per lap
    episode_row: Callable  # evaluation result -> the task's columns of its row
    eval_totals: Callable  # rows -> the task's totals over the evaluation episodes
    eval_metrics: tuple[str, ...]  # the per-episode numbers of an evaluation that go to MLflow
    lap_note: Callable  # lap summary -> its task-specific words on the command line
    keys: dict[str, str]  # task setting -> dotted params key (see rtrrl.cli)
    stages: tuple[str, ...]
    outputs: Outputs
    labels: Labels
    run_prefix: str  # of the MLflow stage names
    logs_mcap: bool  # whether its runs write MCAP logs
    shift_continues: bool  # its shift stage starts from its fine-tuning stage's run (a dvc.yaml dependency)

    @property
    def action_scale(self) -> tuple[float, ...]:
        return action_scale(self.action_low, self.action_high)

    def setting(self, params: Params, name: str):
        """The value of the task setting `name` (`keys`, a dotted params key) in `params`."""
        return functools.reduce(getattr, self.keys[name].split("."), params)

    def censor_low(self, names) -> tuple[float, ...] | None:
        """Behaviour cloning's censoring bounds (`BCConfig.censor_low`) for the named action dimensions that this
        task's policy has: their environment's lower bound, −m (never censored) for the others; None when it has
        none of them. A name no task has is an error (`check_censored`)."""
        check_censored(names)
        if not set(names) & set(self.action_names):
            return None
        return tuple(low if name in names else -m
                     for name, low, m in zip(self.action_names, self.action_low, self.action_scale))


# -- CarRacing -------------------------------------------------------------------------------------------
def _carracing_demos(folder: Path):
    return [(e.obs, e.action) for e in carracing_demos.load_directory(folder)]


def _carracing_env(p: Params, *, shift=None, sun=False, log=None, run=None, learner=False):
    """`log` and `run` are LineTracking's (CarRacing writes no MCAP log). Only the `learner`'s environment takes
    `env.penalty_mode` and `env.penalty_double_count` (the authors' rewards); every evaluation scores ours."""
    if sun:
        raise ValueError("the sun is LineTracking's")
    delta, after = shift or (0.0, 0)
    mode, double = (p.env.penalty_mode, p.env.penalty_double_count) if learner else ("hull", False)
    return carracing.make_carracing(p.env.penalty_k, shift_delta=delta, shift_after_steps=after,
                                    max_episode_steps=p.env.lap_steps, renderer=p.env.renderer,
                                    shaping_gamma=p.finetune.gamma if p.env.tile_shaping else None,
                                    penalty_mode=mode, penalty_double_count=double)


def _carracing_episode_row(result: dict) -> dict:
    """The standard return, and the mean distance from the nearest keypoint (what the penalty charges k per step)."""
    info = result["info"]
    return {"return_standard": info.get("reward_standard", 0.0),
            "mean_centre_distance": info.get("centre_distance", 0.0) / max(result["steps"], 1)}


#: Seed s fine-tunes on track `env.finetune_track + TRACK_STRIDE·s` with `env.track_per_seed`.
TRACK_STRIDE = 1000


def _carracing_lap_track(env, seed: int) -> Callable[[int], int]:
    """Every fine-tuning lap's track for seed `seed`: `env.finetune_track` (+ TRACK_STRIDE·seed with
    `env.track_per_seed`)."""
    track = env.finetune_track + (TRACK_STRIDE * seed if env.track_per_seed else 0)
    return lambda lap: track


def _carracing_totals(rows: list[dict]) -> dict:
    return {"median_return_standard": float(np.median([r["return_standard"] for r in rows]))}


CARRACING = Task(
    "carracing", carracing.ACTION_NAMES, carracing.ACTION_LOW, carracing.ACTION_HIGH, 255.0, _carracing_demos,
    record_demos=lambda p, out, **options: recording.record_carracing(out, p.demos.episodes, p.demos.frames,
                                                                   p.demos.driver_seed, p.env.renderer, **options),
    demo_options=("human", "first_track"),
    demo_metrics=("return", "frames"),
    make_env=_carracing_env,
    selection=lambda p: (carracing.make_carracing(renderer=p.env.renderer), list(carracing.SELECT_SEEDS)),
    eval_seeds=lambda p, seed: list(p.env.eval_tracks),
    finetune_track=lambda p, seed: _carracing_lap_track(p.env, seed),
    evaluates_every_lap=lambda p: p.env.eval_every_lap,
    record=carracing.trajectory_point,
    summed_info=("reward_standard", "centre_distance", "steering_shifted"),
    summarise_trace=carracing.trace_summary,
    episode_row=_carracing_episode_row,
    eval_totals=_carracing_totals,
    eval_metrics=("return", "return_standard", "off_road_fraction"),
    lap_note=lambda lap: f" (standard {lap.get('reward_standard', 0):.1f})",
    keys={"cells": "cells", "laps": "finetune.laps", "adam": "finetune.adam", "shift_laps": "shift.laps",
          "shift_delta": "shift.delta",
          "shift_after": "shift.after_steps", "episodes": "demos.episodes", "frames": "demos.frames"},
    stages=("demos", "pretrain", "evaluate", "finetune", "shift", "ppo"),
    outputs=CARRACING_OUTPUTS,
    labels=Labels("CarRacing", "tracks", "evaluation return (modified)", "off road", ""),
    run_prefix="",
    logs_mcap=False,
    shift_continues=True,  # fine-tuning's 10 laps end at the shift (10 000 steps): the shift drives 10 laps, not 20
)


# -- LineTracking ----------------------------------------------------------------------------------------
def _linetracking_env(p: Params, *, shift=None, sun=False, log=None, run=None, learner=False):
    """The simulator of params' `linetracking` section; with `log`, its run is written to that MCAP file (the
    learner's environment is the same)."""
    lt = p.linetracking
    delta, after = shift or (0.0, 0)
    config = LineTrackingConfig(layout=lt.layout, d_max=lt.d_max, max_lap_steps=lt.max_lap_steps,
                                sun=SunConfig(enabled=sun))
    env = line_tracking.make_linetracking(config, shift_rad=delta, shift_after_steps=after)
    if log is not None:
        env = McapRecorder(env, log, run or {}, event_frame_every=lt.event_frame_every)
    return env


def _linetracking_demos(p: Params, out: Path):
    lt = p.linetracking
    return recording.record_linetracking(out, lt.sessions, lt.frames, p.demos.driver_seed, lt.styles, lt.demo_layouts,
                                     lt.event_frame_every)


def _linetracking_episode_row(result: dict) -> dict:
    info = result["info"]
    return {"interventions": int(info.get("intervention", 0)),
            "mean_distance": info.get("distance", 0.0) / max(result["steps"], 1)}


def _laps_from_start(first_seed, laps: int) -> list:
    """A lap from the start line (reset with `first_seed`), then `laps` − 1 laps that go on where it ended."""
    return [first_seed] + [None] * (laps - 1)


def _linetracking_steering(folder: Path):
    """The sessions' frames and their steering, the policy's one action (as the dataset's own code trains)."""
    return [(obs, action[:, :1]) for obs, action in mmdvs.load_dataset(folder)]


LINETRACKING = Task(
    "linetracking", line_tracking.POLICY_ACTION_NAMES, line_tracking.ACTION_LOW[:1], line_tracking.ACTION_HIGH[:1],
    1.0, _linetracking_steering,
    record_demos=_linetracking_demos,
    demo_options=(),
    demo_metrics=("return", "laps", "interventions"),
    make_env=_linetracking_env,
    selection=lambda p: (line_tracking.make_linetracking(LineTrackingConfig(layout=SELECT_LAYOUT)),
                         _laps_from_start(0, SELECT_LAPS)),
    eval_seeds=lambda p, seed: _laps_from_start(seed, p.linetracking.eval_laps),
    finetune_track=lambda p, seed: None,
    evaluates_every_lap=lambda p: False,  # its per-lap plot is of the fine-tuning laps themselves (the paper's)
    record=line_tracking.trajectory_point,
    summed_info=("intervention", "distance", "steering_shifted", "r_distance", "r_heading", "r_steer_rate"),
    summarise_trace=line_tracking.trace_summary,
    episode_row=_linetracking_episode_row,
    eval_totals=lambda rows: {"interventions": int(sum(r["interventions"] for r in rows))},
    eval_metrics=("return", "interventions", "mean_distance"),
    lap_note=lambda lap: f", {lap.get('intervention', 0):.0f} interventions",
    keys={"cells": "linetracking.cells", "laps": "linetracking.laps", "adam": "linetracking.adam",
          "shift_laps": "linetracking.shift_laps",
          "shift_delta": "linetracking.shift_rad",
          "shift_after": "linetracking.shift_after_steps", "episodes": "linetracking.sessions",
          "frames": "linetracking.frames"},
    stages=("demos", "pretrain", "evaluate", "finetune", "shift", "shift_sun"),
    outputs=LINETRACKING_OUTPUTS,
    labels=Labels("LineTracking", "laps", "cumulative reward per lap", "off the line", " rad"),
    run_prefix="linetracking_",
    logs_mcap=True,
    shift_continues=False,  # the shift comes in the third of fine-tuning's 10 laps
)

TASKS = {task.name: task for task in (CARRACING, LINETRACKING)}


def check_censored(names) -> None:
    """`pretrain.censor` applies to every task: each name must be an action dimension of some task's policy."""
    known = list(dict.fromkeys(name for task in TASKS.values() for name in task.action_names))
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise ValueError(f"unknown action dimension(s) {unknown}: choose from {known}")
DEFAULT_TASK = CARRACING.name  # of the commands' --task
