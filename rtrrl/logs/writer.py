"""Writing a LineTracking run as one ROS 2 MCAP file (read back by `rtrrl.logs.reader`).

Per environment step, stamped with the simulation time: `/pose` geometry_msgs/msg/PoseStamped (the car's
mid-point, yaw as a z-rotation quaternion), `/drive` ackermann_msgs/msg/AckermannDriveStamped (steering
angle, speed), `/rtrrl/reward` std_msgs/msg/Float32, `/rtrrl/intervention` std_msgs/msg/Bool, and every
`event_frame_every`-th step `/dvs/event_frame` sensor_msgs/msg/Image (64 × 128, encoding 8UC2: ON, OFF
interleaved). Metadata records, written first so that a crashed run keeps them: "rtrrl_run" (model, seed,
params as JSON strings) and "rtrrl_track" (the start/finish segment and the line's key points, JSON).
Chunks are small (default 128 KiB) and zstd-compressed: a crash loses at most the open chunk.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

from rtrrl.logs.ros2_types import definition, header, schema_name

MAX_CHUNK = 256 * 1024


@dataclass(frozen=True)
class Topics:
    pose: str = "/pose"
    drive: str = "/drive"
    reward: str = "/rtrrl/reward"
    intervention: str = "/rtrrl/intervention"
    event_frame: str = "/dvs/event_frame"


TYPES = {
    "pose": "geometry_msgs/PoseStamped",
    "drive": "ackermann_msgs/AckermannDriveStamped",
    "reward": "std_msgs/Float32",
    "intervention": "std_msgs/Bool",
    "event_frame": "sensor_msgs/Image",
}


def yaw_quaternion(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": float(np.sin(yaw / 2.0)), "w": float(np.cos(yaw / 2.0))}


class RunLogWriter:
    """`write_step(t_ns, pose=(x, y, yaw), steer, speed, reward, intervention, frame=None)`; `close()` at the end."""

    def __init__(self, path: Path, run: dict, track: dict | None = None, *, topics: Topics = Topics(),
                 chunk_size: int = 128 * 1024, frame_id: str = "map"):
        if not 0 < chunk_size <= MAX_CHUNK:
            raise ValueError(f"chunk_size must be in (0, {MAX_CHUNK}] bytes, got {chunk_size}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.topics, self.frame_id = topics, frame_id
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._schemas = {key: self._writer.register_msgdef(schema_name(t), definition(t)) for key, t in TYPES.items()}
        self._writer.add_metadata("rtrrl_run", {k: v if isinstance(v, str) else json.dumps(v) for k, v in run.items()})
        if track is not None:
            self._writer.add_metadata("rtrrl_track", {k: json.dumps(np.asarray(v).tolist()) for k, v in track.items()})
        self._sequence = 0

    def _write(self, key: str, message: dict, t_ns: int):
        self._writer.write_message(getattr(self.topics, key), self._schemas[key], message, log_time=t_ns,
                                   publish_time=t_ns, sequence=self._sequence)

    def write_step(self, t_ns: int, pose: tuple[float, float, float], steer: float, speed: float, reward: float,
                   intervention: bool, frame: np.ndarray | None = None):
        h = header(t_ns, self.frame_id)
        x, y, yaw = pose
        self._write("pose", {"header": h, "pose": {"position": {"x": x, "y": y, "z": 0.0},
                                                   "orientation": yaw_quaternion(yaw)}}, t_ns)
        self._write("drive", {"header": {**h, "frame_id": "base_link"}, "drive": {
            "steering_angle": float(steer), "steering_angle_velocity": 0.0, "speed": float(speed),
            "acceleration": 0.0, "jerk": 0.0}}, t_ns)
        self._write("reward", {"data": float(reward)}, t_ns)
        self._write("intervention", {"data": bool(intervention)}, t_ns)
        if frame is not None:
            frame = np.ascontiguousarray(frame, np.uint8)
            height, width, channels = frame.shape
            self._write("event_frame", {"header": {**h, "frame_id": "dvs"}, "height": height, "width": width,
                                        "encoding": f"8UC{channels}", "is_bigendian": 0, "step": width * channels,
                                        "data": frame.tobytes()}, t_ns)
        self._sequence += 1

    def close(self):
        if self._file is not None:
            self._writer.finish()
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class McapRecorder(gym.Wrapper):
    """Logs every step of a LineTracking env (the simulator's `info`) to an MCAP file; works for any loop.

    The file is opened at construction and closed by `close()`; `event_frame_every=0` logs no event frames.
    """

    def __init__(self, env: gym.Env, path: Path, run: dict, *, topics: Topics = Topics(), event_frame_every: int = 10,
                 chunk_size: int = 128 * 1024):
        super().__init__(env)
        sim = env.unwrapped
        track = {"start_finish": sim.start_finish, "line": sim.line.points}
        self.log = RunLogWriter(path, run, track, topics=topics, chunk_size=chunk_size)
        self.every, self.steps = int(event_frame_every), 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        t_ns = int(round(info["time"] * 1e9))
        frame = obs if self.every and self.steps % self.every == 0 else None
        self.log.write_step(t_ns, (info["x"], info["y"], info["yaw"]), info["steer"], info["speed"], reward,
                            info["intervention"], frame)
        self.steps += 1
        return obs, reward, terminated, truncated, info

    def close(self):
        self.log.close()
        super().close()
