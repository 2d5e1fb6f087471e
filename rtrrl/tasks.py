"""The two driving tasks, as the one training code path sees them: action box, demonstrations, what to log.

`TASKS[name]` gives the environment's action box (the policy acts on the symmetric box of the same
magnitude, `action_scale`, and the environment clips), the scale of integer observations, a demonstration
loader returning [(observations (T, ...), actions (T, 3))], the per-step trajectory record for lap plots,
and the `info` keys summed per lap. Environments are built by the experiment commands (their settings are
command-line and params.yaml values).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rtrrl.data import carracing_demos, mmdvs
from rtrrl.envs import carracing, line_tracking
from rtrrl.policy import action_scale


@dataclass(frozen=True)
class Task:
    name: str
    action_names: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    obs_max: float  # integer observations are divided by this
    load_demos: Callable[[Path], list[tuple[np.ndarray, np.ndarray]]]
    record: Callable  # (env, info) -> tuple of floats per step
    summed_info: tuple[str, ...]
    summarise_trace: Callable  # (T, columns) rows of `record` -> {name: float} per lap

    @property
    def action_scale(self) -> tuple[float, ...]:
        return action_scale(self.action_low, self.action_high)

    def censor_low(self, names) -> tuple[float, ...] | None:
        """Behaviour cloning's censoring bounds (`BCConfig.censor_low`) for the named action dimensions: their
        environment's lower bound, −m (never censored) for the others; None when no dimension is named."""
        unknown = sorted(set(names) - set(self.action_names))
        if unknown:
            raise ValueError(f"unknown {self.name} action dimension(s) {unknown}: choose from {list(self.action_names)}")
        if not names:
            return None
        return tuple(low if name in names else -m
                     for name, low, m in zip(self.action_names, self.action_low, self.action_scale))


def _carracing_demos(folder: Path):
    return [(e.obs, e.action) for e in carracing_demos.load_directory(folder)]


TASKS = {
    "carracing": Task(
        "carracing", carracing.ACTION_NAMES, carracing.ACTION_LOW, carracing.ACTION_HIGH, 255.0, _carracing_demos,
        carracing.trajectory_point, ("reward_standard", "centre_distance", "steering_shifted"),
        carracing.trace_summary,
    ),
    "linetracking": Task(
        "linetracking", line_tracking.ACTION_NAMES, line_tracking.ACTION_LOW, line_tracking.ACTION_HIGH, 1.0, mmdvs.load_dataset,
        line_tracking.trajectory_point,
        ("intervention", "distance", "steering_shifted", "r_distance", "r_heading", "r_steer_rate", "r_speed"),
        line_tracking.trace_summary,
    ),
}
