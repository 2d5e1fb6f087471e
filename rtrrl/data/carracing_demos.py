"""CarRacing demonstration episodes, one `.npz` file per episode.

Fields (all required):

| field        | dtype   | shape          | meaning                                           |
|--------------|---------|----------------|---------------------------------------------------|
| `obs`        | uint8   | (T, 96, 96, 3) | RGB frame seen before the action                  |
| `action`     | float32 | (T, 3)         | steer ∈ [−1, 1], gas ∈ [0, 1], brake ∈ [0, 1]     |
| `reward`     | float32 | (T,)           | the environment's standard reward after the action|
| `track_seed` | int64   | ()             | seed of the track (`env.reset(seed=...)`)         |
| `driver`     | str     | ()             | JSON: driver name and settings                    |
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtrrl.data.checked_npz import DemoFormatError, load_checked

FRAME = (96, 96, 3)
SCHEMA = {
    "obs": (np.uint8, (None,) + FRAME),
    "action": (np.float32, (None, 3)),
    "reward": (np.float32, (None,)),
    "track_seed": (np.int64, ()),
    "driver": (np.str_, ()),
}


@dataclass(frozen=True)
class Episode:
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    track_seed: int
    driver: dict
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.obs)


def save_episode(path: Path, episode: Episode) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")  # a process of its own: two studies may record one folder
    np.savez_compressed(
        tmp, obs=episode.obs.astype(np.uint8), action=episode.action.astype(np.float32),
        reward=episode.reward.astype(np.float32), track_seed=np.int64(episode.track_seed),
        driver=np.str_(json.dumps(episode.driver, sort_keys=True)),
    )
    tmp.replace(path)  # never leave a half-written episode under the final name
    return path


def load_episode(path: Path) -> Episode:
    """Load and validate one episode; errors name the file and the field."""
    path = Path(path)
    fields = load_checked(path, SCHEMA)
    lengths = {name: len(fields[name]) for name in ("obs", "action", "reward")}
    if len(set(lengths.values())) != 1:
        raise DemoFormatError(f"{path}: fields obs, action, reward differ in length: {lengths}")
    return Episode(
        fields["obs"], fields["action"], fields["reward"], int(fields["track_seed"]),
        json.loads(str(fields["driver"])), path,
    )


def load_directory(folder: Path) -> list[Episode]:
    files = sorted(Path(folder).glob("episode_*.npz"))
    if not files:
        raise DemoFormatError(f"{folder}: no episode_*.npz files")
    return [load_episode(f) for f in files]
