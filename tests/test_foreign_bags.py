"""Bags as a real car records them, written here with mcap-ros2-support alone and the standard ROS 2 message
definitions spelled out below (no rtrrl code writes them): every accepted pose type, TF, rosbag2 folders
(whole, split, left without metadata.yaml by a killed recorder), and the errors for what a bag does not hold.

The car circles the origin (radius 1 m, counter-clockwise, 40 Hz, 10 s a lap); the start/finish segment
crosses the circle at (1, 0)."""

import json
import subprocess
import sys
import warnings
from dataclasses import replace

import numpy as np
import pytest
import yaml
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer

from rtrrl.logs.laps import json_rows, main, segment_laps
from rtrrl.logs.reader import POSE_TYPES, DamagedLogWarning, RunLogError, read_run_log
from rtrrl.logs.writer import Topics

# standard ROS 2 .msg definitions, as `ros2 bag record` stores them (a type's own text, then each dependency
# after a line of 80 "=" and "MSG: pkg/Type")
MSG = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "# Standard metadata for higher-level stamped data types.\n"
                       "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/Float32": "float32 data\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose\n",
    "geometry_msgs/PoseWithCovariance": "Pose pose\n\n# Row-major 6x6 covariance (x, y, z, rotation about X, Y, Z)\n"
                                        "float64[36] covariance\n",
    "geometry_msgs/PoseWithCovarianceStamped": "std_msgs/Header header\nPoseWithCovariance pose\n",
    "geometry_msgs/Twist": "Vector3  linear\nVector3  angular\n",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "nav_msgs/Odometry": (
        "# This represents an estimate of a position and velocity in free space.\n"
        "# The pose in this message should be specified in the coordinate frame given by header.frame_id\n"
        "# The twist in this message should be specified in the coordinate frame given by the child_frame_id\n\n"
        "# Includes the frame id of the pose parent.\nstd_msgs/Header header\n\n"
        "# Frame id the pose points to. The twist is in this coordinate frame.\nstring child_frame_id\n\n"
        "# Estimated pose that is typically relative to a fixed world frame.\n"
        "geometry_msgs/PoseWithCovariance pose\n\n"
        "# Estimated linear and angular velocity relative to child_frame_id.\n"
        "geometry_msgs/TwistWithCovariance twist\n"),
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation\n",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}
HEADER = ["std_msgs/Header", "builtin_interfaces/Time"]
POSE = ["geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion"]
WITH_COVARIANCE = ["geometry_msgs/PoseWithCovariance", *POSE]
TWIST = ["geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist", "geometry_msgs/Vector3"]
DEFINED_BY = {  # ROS 2 type → its own definition, then its dependencies
    "geometry_msgs/msg/Pose": POSE,
    "geometry_msgs/msg/PoseStamped": ["geometry_msgs/PoseStamped", *HEADER, *POSE],
    "geometry_msgs/msg/PoseWithCovariance": WITH_COVARIANCE,
    "geometry_msgs/msg/PoseWithCovarianceStamped": ["geometry_msgs/PoseWithCovarianceStamped", *HEADER,
                                                    *WITH_COVARIANCE],
    "nav_msgs/msg/Odometry": ["nav_msgs/Odometry", *HEADER, *WITH_COVARIANCE, *TWIST],
    "tf2_msgs/msg/TFMessage": ["tf2_msgs/TFMessage", "geometry_msgs/TransformStamped", *HEADER,
                               "geometry_msgs/Transform", "geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
    "std_msgs/msg/Float32": ["std_msgs/Float32"],
}


def definition(ros_type: str) -> str:
    own, *deps = DEFINED_BY[ros_type]
    return MSG[own] + "".join(f"{'=' * 80}\nMSG: {dep}\n{MSG[dep]}" for dep in deps)


T0, STEP_NS, PER_LAP = 1_700_000_000_000_000_000, 25_000_000, 400
SEGMENT = ["0.5", "0", "1.5", "0"]  # A→B: counter-clockwise driving crosses it from its right to its left


def circle(start: float, laps: float) -> list[tuple[int, float, float, float]]:
    """(t_ns, x, y, yaw) of the car from angle `start` on for `laps` laps."""
    theta = start + 2 * np.pi * np.arange(int(laps * PER_LAP)) / PER_LAP
    return [(T0 + k * STEP_NS, float(np.cos(a)), float(np.sin(a)), float(a + np.pi / 2)) for k, a in enumerate(theta)]


def header(t: int, frame: str) -> dict:
    return {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": frame}


def pose(x: float, y: float, yaw: float) -> dict:
    return {"position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": np.sin(yaw / 2), "w": np.cos(yaw / 2)}}


def transform(t: int, parent: str, child: str, x: float, y: float, yaw: float) -> dict:
    p = pose(x, y, yaw)
    return {"header": header(t, parent), "child_frame_id": child,
            "transform": {"translation": p["position"], "rotation": p["orientation"]}}


COVARIANCE = [0.01 if i % 7 == 0 else 0.0 for i in range(36)]
ZERO = {"x": 0.0, "y": 0.0, "z": 0.0}
MESSAGE = {  # ROS 2 type → message of the car at (t, x, y, yaw)
    "geometry_msgs/msg/Pose": lambda t, *xyw: pose(*xyw),
    "geometry_msgs/msg/PoseStamped": lambda t, *xyw: {"header": header(t, "map"), "pose": pose(*xyw)},
    "geometry_msgs/msg/PoseWithCovariance": lambda t, *xyw: {"pose": pose(*xyw), "covariance": COVARIANCE},
    "geometry_msgs/msg/PoseWithCovarianceStamped": lambda t, *xyw: {
        "header": header(t, "map"), "pose": {"pose": pose(*xyw), "covariance": COVARIANCE}},
    "nav_msgs/msg/Odometry": lambda t, *xyw: {
        "header": header(t, "map"), "child_frame_id": "base_link",
        "pose": {"pose": pose(*xyw), "covariance": COVARIANCE},
        "twist": {"twist": {"linear": {**ZERO, "x": 0.63}, "angular": {**ZERO, "z": 0.63}}, "covariance": COVARIANCE}},
    "tf2_msgs/msg/TFMessage": lambda t, *xyw: {"transforms": [
        transform(t, "map", "odom", 0.0, 0.0, 0.0), transform(t, "odom", "base_link", *xyw)]},
}


def write_mcap(path, topic: str, ros_type: str, track) -> None:
    """One ROS 2 MCAP file: the pose topic and a /speed topic, in small chunks (a cut file keeps most of them)."""
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=16 * 1024)
        schema, speed = writer.register_msgdef(ros_type, definition(ros_type)), writer.register_msgdef(
            "std_msgs/msg/Float32", definition("std_msgs/msg/Float32"))
        for t, *xyw in track:
            writer.write_message(topic, schema, MESSAGE[ros_type](t, *xyw), log_time=t, publish_time=t)
            writer.write_message("/speed", speed, {"data": 0.63}, log_time=t, publish_time=t)
        writer.finish()


def record_rosbag2(folder, topic: str, ros_type: str, track, splits: int = 1):
    """A rosbag2 folder as `ros2 bag record -s mcap` (Humble) leaves it: split files and metadata.yaml."""
    folder.mkdir()
    parts = np.array_split(np.arange(len(track)), splits)
    names = [f"{folder.name}_{i}.mcap" for i in range(splits)]
    for name, part in zip(names, parts):
        write_mcap(folder / name, topic, ros_type, [track[k] for k in part])

    def span(part):
        return {"starting_time": {"nanoseconds_since_epoch": track[part[0]][0]},
                "duration": {"nanoseconds": track[part[-1]][0] - track[part[0]][0]}, "message_count": 2 * len(part)}

    qos = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n"
           "    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n"
           "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
           "  avoid_ros_namespace_conventions: false")
    topics = [{"topic_metadata": {"name": name, "type": kind, "serialization_format": "cdr",
                                  "offered_qos_profiles": qos}, "message_count": len(track)}
              for name, kind in [(topic, ros_type), ("/speed", "std_msgs/msg/Float32")]]
    info = {"version": 5, "storage_identifier": "mcap", **span(np.arange(len(track))),
            "topics_with_message_count": topics, "compression_format": "", "compression_mode": "",
            "relative_file_paths": names, "files": [{"path": n, **span(p)} for n, p in zip(names, parts)]}
    (folder / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    return folder


def laps_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rtrrl.logs.laps", *map(str, args)], capture_output=True, text=True)


def reject_constant(name):
    raise ValueError(f"not strict JSON: {name}")


@pytest.mark.parametrize("ros_type", POSE_TYPES)
def test_every_pose_type_gives_the_same_laps_and_yaw(tmp_path, ros_type):
    """Starting 5 cm past the segment: lap 0 is complete (9.92 s), lap 1 takes 10 s, lap 2 is cut off."""
    topic = "/tf" if ros_type == "tf2_msgs/msg/TFMessage" else "/car/pose"
    track = circle(0.05, 2.5)
    write_mcap(tmp_path / "car.mcap", topic, ros_type, track)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        log = read_run_log(tmp_path / "car.mcap", Topics(pose=topic))
    assert log.channels[topic] == ros_type
    want = np.array(track, np.float64)
    assert np.allclose(log.poses[:, 1:3], want[:, 1:3])
    assert np.allclose(np.cos(log.poses[:, 3] - want[:, 3]), 1.0)
    laps = segment_laps(log, np.array(SEGMENT, float).reshape(2, 2))
    assert [lap.complete for lap in laps] == [True, True, False]
    assert [lap.duration for lap in laps[:2]] == pytest.approx([(1 - 0.05 / (2 * np.pi)) * 10, 10.0], abs=0.03)
    assert all(lap.reward is None and lap.mean_distance is None for lap in laps)  # no reward topic, no line


@pytest.mark.parametrize("start, complete", [(0.05, True), (-0.05, False), (0.6, False), (-np.pi / 2, False)])
def test_the_first_lap_is_complete_only_when_the_recording_starts_just_past_the_segment(tmp_path, start, complete):
    """5 cm past: complete; 5 cm before (a one-step "lap" to the segment), 56 cm past or mid-lap: partial."""
    write_mcap(tmp_path / "car.mcap", "/pose", "geometry_msgs/msg/Pose", circle(start, 2.2))
    laps = segment_laps(read_run_log(tmp_path / "car.mcap"), np.array(SEGMENT, float).reshape(2, 2))
    assert len(laps) >= 3 and laps[0].complete is complete
    assert all(lap.complete for lap in laps[1:-1]) and not laps[-1].complete


def test_odometry_in_a_split_rosbag2_folder_gives_the_right_laps_as_strict_json(tmp_path, capsys):
    """`ros2 bag record -s mcap` of a car's localiser (nav_msgs/Odometry) that starts mid-lap, split in 2 files."""
    bag = record_rosbag2(tmp_path / "rosbag2_2025_05_01-10_00_00", "/pf/pose/odom", "nav_msgs/msg/Odometry",
                         circle(-np.pi / 2, 2.5), splits=2)
    out = laps_cli(bag, "--pose-topic", "/pf/pose/odom", "--start-finish", *SEGMENT, "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout, parse_constant=reject_constant)
    assert [row["complete"] for row in rows] == [False, True, True, False]  # a quarter lap in, then cut off
    assert [row["duration"] for row in rows[:3]] == pytest.approx([2.5, 10.0, 10.0], abs=0.03)
    assert all(row["reward"] is None and row["mean_distance"] is None for row in rows)
    assert sum(row["poses"] for row in rows) == 1000

    main([str(bag), "--pose-topic", "/pf/pose/odom", "--start-finish", *SEGMENT])
    table = capsys.readouterr().out.strip().splitlines()
    assert table[0] == f"times in s since the first pose, at log time {T0 * 1e-9:.3f} s" and table[1].startswith("lap")
    assert len(table) == 2 + len(rows)  # epoch log times (1.7e9 s) would not fit the columns
    since_first = [f"{rows[1][k] - rows[0]['start_time']:.2f}" for k in ("start_time", "end_time")]
    assert table[3].split()[1:6] == [*since_first, "10.00", "-", "0"]  # duration, no reward topic, no interventions
    assert since_first[0] == f"{rows[0]['duration']:.2f}" and rows[0]["start_time"] == T0 * 1e-9  # JSON: log times

    first_file = read_run_log(bag / f"{bag.name}_0.mcap", Topics(pose="/pf/pose/odom"))  # one split on its own
    assert len(first_file.poses) == 500 and first_file.damage is None


def test_a_killed_recorder_leaves_a_folder_without_metadata_whose_intact_laps_are_kept(tmp_path):
    """12 split files (so that _10 and _11 sort after _9), no metadata.yaml, the last file cut mid-chunk."""
    track = circle(-np.pi / 2, 2.5)
    whole = record_rosbag2(tmp_path / "whole", "/odom", "nav_msgs/msg/Odometry", track, splits=12)
    killed = record_rosbag2(tmp_path / "killed", "/odom", "nav_msgs/msg/Odometry", track, splits=12)
    (killed / "metadata.yaml").unlink()
    last = killed / "killed_11.mcap"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    segment = np.array(SEGMENT, float).reshape(2, 2)
    full = segment_laps(read_run_log(whole, Topics(pose="/odom")), segment)
    with pytest.warns(DamagedLogWarning, match=r"killed_11\.mcap: damaged at byte \d+"):
        log = read_run_log(killed, Topics(pose="/odom"))
    assert 900 < len(log.poses) < 1000
    laps = segment_laps(log, segment)
    assert [lap.complete for lap in laps] == [False, True, True, False]
    assert laps[:3] == full[:3]


def test_a_missing_topic_is_an_error_that_lists_the_topics_present(tmp_path):
    bag = record_rosbag2(tmp_path / "bag", "/pf/pose/odom", "nav_msgs/msg/Odometry", circle(0.0, 0.2))
    out = laps_cli(bag, "--start-finish", *SEGMENT)  # the default pose topic, /pose, is not in the bag
    assert out.returncode != 0 and out.stdout == ""
    assert (f"{bag}: no topic /pose; topics present: /pf/pose/odom (nav_msgs/msg/Odometry), "
            "/speed (std_msgs/msg/Float32)") in out.stderr


def test_a_missing_tf_child_frame_is_an_error_that_lists_the_frames_present(tmp_path):
    write_mcap(tmp_path / "tf.mcap", "/tf", "tf2_msgs/msg/TFMessage", circle(0.0, 0.2))
    with pytest.raises(RunLogError, match="no transform to child frame 'laser' on /tf; child frames present: "
                                          "base_link, odom"):
        read_run_log(tmp_path / "tf.mcap", Topics(pose="/tf"), child_frame="laser")


@pytest.mark.parametrize("topics, expected", [
    (Topics(pose="/speed"), "geometry_msgs/msg/PoseStamped, geometry_msgs/msg/Pose, "),
    (Topics(pose="/odom", intervention="/speed"), "std_msgs/msg/Bool"),
])
def test_a_topic_of_another_type_is_a_type_error_not_damage(tmp_path, topics, expected):
    write_mcap(tmp_path / "car.mcap", "/odom", "nav_msgs/msg/Odometry", circle(0.0, 0.2))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RunLogError) as err:
            read_run_log(tmp_path / "car.mcap", topics)
    assert f"car.mcap: topic /speed is std_msgs/msg/Float32; expected one of {expected}" in str(err.value)


def test_a_message_that_does_not_fit_its_definition_is_a_type_error_not_damage(tmp_path):
    path = tmp_path / "short.mcap"
    with open(path, "wb") as f:
        writer = McapWriter(f)
        writer.start(profile="ros2")
        schema = writer.register_schema("geometry_msgs/msg/PoseStamped", "ros2msg",
                                        definition("geometry_msgs/msg/PoseStamped").encode())
        channel = writer.register_channel("/pose", "cdr", schema)
        writer.add_message(channel, log_time=T0, publish_time=T0, data=b"\x00\x01\x00\x00\x07")
        writer.finish()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RunLogError, match=r"short.mcap: a message on /pose at log time \d+ ns does not decode "
                                              "as its definition geometry_msgs/msg/PoseStamped"):
            read_run_log(path)


@pytest.mark.parametrize("change, message", [
    ({"storage_identifier": "sqlite3"}, "storage 'sqlite3'; expected 'mcap'"),
    ({"compression_mode": "FILE", "compression_format": "zstd"}, "compression mode 'FILE'; expected none"),
])
def test_bags_this_reader_does_not_read_are_named_as_such(tmp_path, change, message):
    bag = record_rosbag2(tmp_path / "bag", "/odom", "nav_msgs/msg/Odometry", circle(0.0, 0.2))
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"].update(change)
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(RunLogError, match=f"bag: {message}"):
        read_run_log(bag, Topics(pose="/odom"))


def test_an_sqlite3_bag_file_is_named_as_such_not_damage(tmp_path):
    import sqlite3

    db3 = tmp_path / "rosbag2_2025_05_01-10_00_00_0.db3"
    with sqlite3.connect(db3) as db:  # what rosbag2's sqlite3 storage writes: a database with a messages table
        db.execute("CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB)")
    db.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RunLogError, match=rf"{db3.name}: not an MCAP file \(an SQLite3 database, a rosbag2 "
                                              r"\.db3 bag\?\); expected MCAP \(record with `ros2 bag record -s mcap`"):
            read_run_log(db3)
    out = laps_cli(db3, "--start-finish", *SEGMENT)
    assert out.returncode == 1 and out.stdout == "" and out.stderr.count("\n") == 1, out.stderr
    text = tmp_path / "notes.mcap"
    text.write_text("not a bag at all")
    with pytest.raises(RunLogError, match=r"notes.mcap: not an MCAP file \(it starts with b'not a ba'\)"):
        read_run_log(text)


@pytest.mark.parametrize("content, message", [
    (None, "line file not found"),
    ("x,y\n0,0\n1,0\n1,1\n", "not a CSV of x,y key points"),  # a header row
    ("0,0\n1,1\n", "2 row(s) of 2 column(s); expected at least 3 rows of x,y key points"),
    ("0\n1\n2\n", "3 row(s) of 1 column(s); expected at least 3 rows"),
    ("", "0 row(s) of 1 column(s)"),
    ("0,0\n1,nan\n1,1\n", "non-finite key points; expected finite x,y"),
])
def test_a_missing_or_bad_line_file_is_one_line_naming_it(tmp_path, content, message):
    write_mcap(tmp_path / "car.mcap", "/pose", "geometry_msgs/msg/Pose", circle(0.05, 1.2))
    line = tmp_path / "keypoints.csv"
    if content is not None:
        line.write_text(content)
    out = laps_cli(tmp_path / "car.mcap", "--start-finish", *SEGMENT, "--line", line)
    assert out.returncode == 1 and out.stdout == "", out.stderr
    assert out.stderr.startswith(f"error: {line}: {message}") and out.stderr.count("\n") == 1, out.stderr


def test_help_lists_the_accepted_types_and_the_defaults(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    text = capsys.readouterr().out
    assert exit_.value.code == 0 and "SPEC" not in text
    assert all(ros_type in text for ros_type in POSE_TYPES)
    for default in ["(default: /pose)", "(default: base_link)", "(default: /rtrrl/reward)",
                    "(default: /rtrrl/intervention)", "(default: 0.5)", "std_msgs/msg/Bool"]:
        assert default in " ".join(text.split()), default


def test_json_rows_are_strict_even_for_a_nan_reward(tmp_path):
    write_mcap(tmp_path / "car.mcap", "/pose", "geometry_msgs/msg/PoseStamped", circle(0.05, 1.2))
    laps = segment_laps(read_run_log(tmp_path / "car.mcap"), np.array(SEGMENT, float).reshape(2, 2))
    rows = json.loads(json_rows([replace(laps[0], reward=float("nan")), *laps[1:]]), parse_constant=reject_constant)
    assert rows[0]["reward"] is None and rows[0]["duration"] == pytest.approx(laps[0].duration)
