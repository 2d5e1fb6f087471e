"""Reading ROS 2 run logs robustly: every intact message before any damage, never a crash on damage.

A run log is one MCAP file or a rosbag2 folder (what `ros2 bag record -s mcap` writes: metadata.yaml and
one .mcap file per split; a folder without metadata.yaml, left by a killed recorder, is read as its .mcap
files in split order). Messages are decoded with the ROS 2 definitions each file carries, so any standard
or custom type is understood; the pose topic may carry any type in `POSE_TYPES`.

Each file is read as a stream of records with CRC validation (a seeking reader returns nothing from a file
without a footer, and a flipped bit inside a compressed chunk passes unnoticed without CRCs). At the first
damaged record — truncation, a CRC mismatch, garbage — reading stops with a `DamagedLogWarning` naming the
file and the byte offset, and everything decoded before it is returned. Asking for what the log does not
hold — a missing topic or frame, a topic of another type, a message that does not decode as its own
definition, an SQLite3 or file-compressed bag — is a `RunLogError`, never damage.
"""

from __future__ import annotations

import json
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import reduce
from pathlib import Path, PurePath

import numpy as np
import yaml
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from rtrrl.logs.writer import Topics

# pose types: attributes leading from the message to its geometry_msgs/Pose
POSE_FIELDS = {
    "geometry_msgs/msg/PoseStamped": ("pose",),
    "geometry_msgs/msg/Pose": (),
    "geometry_msgs/msg/PoseWithCovarianceStamped": ("pose", "pose"),
    "geometry_msgs/msg/PoseWithCovariance": ("pose",),
    "nav_msgs/msg/Odometry": ("pose", "pose"),
}
TF = "tf2_msgs/msg/TFMessage"  # a pose is the transform whose child_frame_id is the asked-for frame
POSE_TYPES = (*POSE_FIELDS, TF)
SCALAR_TYPES = {"reward": ("std_msgs/msg/Float32", "std_msgs/msg/Float64"), "intervention": ("std_msgs/msg/Bool",)}
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"


class DamagedLogWarning(UserWarning):
    """A run log that is truncated or corrupt; the messages before the damage were read."""


class RunLogError(ValueError):
    """A run log that does not hold what was asked for (see the module docstring)."""


@dataclass
class RunLog:
    """Decoded contents of one run log. Arrays are in file order; times are the records' log times in seconds
    (one clock for every topic, so that a pose and the reward of the same step share a time exactly)."""

    path: Path
    topics: Topics = Topics()
    channels: dict = field(default_factory=dict)  # topic → type, for every topic read
    metadata: dict = field(default_factory=dict)  # record name → {key: value}
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # (N, 4): t, x, y, yaw
    rewards: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2): t, r
    interventions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2): t, flag
    event_frames: int = 0
    damage: str | None = None  # where and why reading stopped early ("damaged at byte N of M (...)"); None: intact

    def track(self) -> dict:
        """{"start_finish": (2, 2), "line": (N, 2)} from the "rtrrl_track" metadata, if the log has it."""
        raw = self.metadata.get("rtrrl_track", {})
        try:
            track = {k: np.asarray(json.loads(v), np.float64) for k, v in raw.items()}
        except (ValueError, TypeError) as err:
            raise RunLogError(f"{self.path}: its rtrrl_track metadata is not JSON arrays of numbers ({err})") from None
        shapes = {"start_finish": lambda a: a.shape == (2, 2), "line": lambda a: a.ndim == 2 and a.shape[1] == 2}
        if bad := [k for k, fits in shapes.items() if k in track and not fits(track[k])]:
            raise RunLogError(f"{self.path}: its rtrrl_track metadata has {', '.join(bad)} of another shape")
        return track

    def has_rewards(self) -> bool:
        return self.topics.reward in self.channels


@dataclass(frozen=True)
class _Damage:
    offset: int | None
    error: Exception


def _yaw(q) -> float:
    return float(2.0 * np.arctan2(q.z, q.w)) if q.x == 0.0 and q.y == 0.0 else float(
        np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y**2 + q.z**2)))


def _split_index(path: Path) -> int:
    match = re.search(r"(\d+)$", path.stem)
    return int(match.group(1)) if match else -1


def bag_files(path: Path) -> list[Path]:
    """The MCAP files of a run log in recording order: the file itself, or a rosbag2 folder's files."""
    if not path.is_dir():
        return [path]
    meta_path = path / "metadata.yaml"
    if not meta_path.exists():
        files = sorted(path.glob("*.mcap"), key=_split_index)
        if not files:
            raise RunLogError(f"{path}: a folder without metadata.yaml or .mcap files; expected a rosbag2 folder")
        return files
    try:
        meta = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
        storage, names = meta["storage_identifier"], meta["relative_file_paths"]
    except (yaml.YAMLError, TypeError, KeyError) as err:
        raise RunLogError(f"{meta_path}: not rosbag2 metadata ({type(err).__name__}: {err}); expected "
                          "rosbag2_bagfile_information with storage_identifier and relative_file_paths") from err
    if storage != "mcap":
        raise RunLogError(f"{path}: storage {storage!r}; expected 'mcap' (record with `ros2 bag record -s mcap`, "
                          "or convert the bag with `ros2 bag convert`)")
    if (meta.get("compression_mode") or "none").lower() != "none":
        raise RunLogError(f"{path}: compression mode {meta['compression_mode']!r}; expected none (`ros2 bag "
                          "convert` writes an uncompressed copy; MCAP's own chunk compression is read as it is)")
    files = [path / PurePath(name).name for name in names]  # older bags list "folder/file"
    if missing := [f.name for f in files if not f.exists()]:
        raise RunLogError(f"{meta_path}: lists files that are missing: {', '.join(missing)}")
    return files


def _check_mcap(path: Path):
    """A `RunLogError` for a file that does not start with the MCAP magic; a start cut inside it (a file of
    fewer bytes) is left to the reader, as damage."""
    with open(path, "rb") as f:
        head = f.read(len(SQLITE_MAGIC))
    if head[: len(MCAP_MAGIC)] == MCAP_MAGIC[: len(head)]:
        return
    what = "an SQLite3 database, a rosbag2 .db3 bag?" if head == SQLITE_MAGIC else f"it starts with {head[:8]!r}"
    raise RunLogError(f"{path}: not an MCAP file ({what}); expected MCAP (record with `ros2 bag record -s mcap`, "
                      "or convert the bag with `ros2 bag convert`)")


def _intact_records(path: Path) -> Iterator:
    """The records of one MCAP file up to its first damaged one, then a `_Damage` if there is one."""
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        records = iter(reader.records)
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as err:  # noqa: BLE001 — any damage ends the read; what came before is kept
                yield _Damage(getattr(getattr(reader, "_stream", None), "count", None), err)
                return
            yield record


def _check_type(path: Path, channel: Channel, schema: Schema | None, expected: tuple[str, ...]):
    name = schema.name if schema is not None else "(no schema)"
    if name not in expected:
        raise RunLogError(f"{path}: topic {channel.topic} is {name}; expected one of {', '.join(expected)}")
    if channel.message_encoding != "cdr" or schema.encoding != "ros2msg":
        raise RunLogError(f"{path}: topic {channel.topic} ({name}) is encoded {channel.message_encoding} with a "
                          f"{schema.encoding} schema; expected cdr with a ros2msg schema")


def _planar(position, orientation) -> tuple[float, float, float]:
    return float(position.x), float(position.y), _yaw(orientation)


def _poses_of(msg, type_name: str, child_frame: str, child_frames: set) -> list[tuple[float, float, float]]:
    """(x, y, yaw) of each pose in one decoded pose message (a TF message holds zero or more)."""
    if type_name != TF:
        pose = reduce(getattr, POSE_FIELDS[type_name], msg)
        return [_planar(pose.position, pose.orientation)]
    child_frames.update(t.child_frame_id for t in msg.transforms)
    return [_planar(t.transform.translation, t.transform.rotation) for t in msg.transforms
            if t.child_frame_id == child_frame]


def _check_found(log: RunLog, child_frame: str, child_frames: set):
    """A pose topic (or TF child frame) absent from an intact log is an error naming what is there; a log that
    recorded nothing at all (a run closed before its first step) is none."""
    pose_topic = log.topics.pose
    if pose_topic not in log.channels and log.channels:
        present = ", ".join(f"{topic} ({type_name})" for topic, type_name in sorted(log.channels.items()))
        raise RunLogError(f"{log.path}: no topic {pose_topic}; topics present: {present}")
    if log.channels.get(pose_topic) == TF and len(log.poses) == 0:
        raise RunLogError(f"{log.path}: no transform to child frame {child_frame!r} on {pose_topic}; "
                          f"child frames present: {', '.join(sorted(child_frames)) or 'none'}")


@dataclass
class _Found:
    poses: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    interventions: list = field(default_factory=list)
    child_frames: set = field(default_factory=set)  # every child frame of a TF pose topic


def _decode(file: Path, decoders: DecoderFactory, channel: Channel, schema: Schema, record: Message):
    try:
        return decoders.decoder_for(channel.message_encoding, schema)(record.data)
    except Exception as err:  # noqa: BLE001 — the bytes passed their CRC: the definition does not fit them
        raise RunLogError(f"{file}: a message on {channel.topic} at log time {record.log_time} ns does not "
                          f"decode as its definition {schema.name}: {err}") from err


def _read_file(file: Path, log: RunLog, child_frame: str, found: _Found) -> _Damage | None:
    """Add the wanted topics of one MCAP file to `log` and `found`; the damage that ended the read, if any."""
    topics = log.topics
    expected = {topics.pose: POSE_TYPES, topics.reward: SCALAR_TYPES["reward"],
                topics.intervention: SCALAR_TYPES["intervention"]}
    schemas, channels, decoders = {}, {}, DecoderFactory()  # ids are per file
    _check_mcap(file)
    for record in _intact_records(file):
        if isinstance(record, _Damage):
            return record
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            schema = schemas.get(record.schema_id)
            if record.topic in expected:
                _check_type(file, record, schema, expected[record.topic])
            channels[record.id] = record
            log.channels[record.topic] = schema.name if schema is not None else "(no schema)"
        elif isinstance(record, Metadata):
            log.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message) and record.channel_id in channels:
            channel = channels[record.channel_id]
            if channel.topic == topics.event_frame:
                log.event_frames += 1
            elif channel.topic in expected:
                schema = schemas[channel.schema_id]
                msg, t = _decode(file, decoders, channel, schema, record), record.log_time * 1e-9
                if channel.topic == topics.pose:
                    found.poses += [(t, *pose) for pose in _poses_of(msg, schema.name, child_frame, found.child_frames)]
                elif channel.topic == topics.reward:
                    found.rewards.append((t, msg.data))
                else:
                    found.interventions.append((t, float(msg.data)))
    return None


def read_run_log(path: Path, topics: Topics | None = None, child_frame: str = "base_link") -> RunLog:
    """Decode the pose, reward, intervention and event-frame topics of `path` (see module docstring);
    `child_frame` picks the transform that is the car's pose when the pose topic is TF."""
    path = Path(path)
    log, found = RunLog(path, topics or Topics()), _Found()
    for file in bag_files(path):
        damage = _read_file(file, log, child_frame, found)
        if damage is not None:
            where = "" if file == path else f"{file.name} "
            log.damage = (f"{where}damaged at byte {damage.offset} of {file.stat().st_size} "
                          f"({type(damage.error).__name__}: {damage.error})")
            warnings.warn(f"{file}: damaged at byte {damage.offset} of {file.stat().st_size} "
                          f"({type(damage.error).__name__}: {damage.error}); read {len(found.poses)} poses, "
                          f"{len(found.rewards)} rewards before the damage", DamagedLogWarning, stacklevel=2)
            break
    log.poses = np.asarray(found.poses, np.float64).reshape(-1, 4)
    log.rewards = np.asarray(found.rewards, np.float64).reshape(-1, 2)
    log.interventions = np.asarray(found.interventions, np.float64).reshape(-1, 2)
    if log.damage is None:
        _check_found(log, child_frame, found.child_frames)
    return log
