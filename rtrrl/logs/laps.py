"""Lap segmentation of a run log: one row per crossing of the start/finish segment.

    python -m rtrrl.logs.laps runs/linetracking/finetune/lrcssm_0/log.mcap
    python -m rtrrl.logs.laps rosbag2_2025_05_01-10_00_00/ --pose-topic /pf/pose/odom --start-finish 0.3 -1.2 -0.2 -1.2
    python -m rtrrl.logs.laps real_car.mcap --pose-topic /tf --child-frame base_link --line keypoints.csv

The log is an MCAP file or a rosbag2 folder (metadata.yaml + .mcap). A lap ends at the first pose past the
segment in the driving direction (crossed from the right of A→B to its left, `rtrrl.geometry.LapCounter`: the
simulator's own rule); moves onto a pose flagged as an operator intervention are not tested. Per lap:
start/end time (the previous lap's end, or the first pose; log times in JSON, seconds since the first pose in
the table, whose first line gives that pose's log time), duration, the sum of the reward topic in
(start, end], interventions, and the mean/max distance of its poses to the line (when key points of the line
are known); a value the log cannot give (no reward topic, no line) is empty: "-" in the table, null in JSON.
A lap is complete when it starts and ends at the segment: the first lap only when the recording starts at
most `--start-within` metres past the segment, a trailing lap that has not crossed yet never.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rtrrl.geometry import ClosedPolyline, LapCounter, side
from rtrrl.logs.reader import POSE_TYPES, SCALAR_TYPES, TF, DamagedLogWarning, RunLog, RunLogError, read_run_log
from rtrrl.logs.writer import Topics

START_WITHIN = 0.5  # m; the simulator starts a run 0.1 m past the segment


@dataclass(frozen=True)
class Lap:
    index: int
    start_time: float
    end_time: float
    duration: float
    reward: float | None  # None: the log has no reward topic
    interventions: int
    mean_distance: float | None  # None: no line
    max_distance: float | None
    poses: int
    complete: bool


def _flags_at(times: np.ndarray, flagged: np.ndarray, tolerance: float) -> np.ndarray:
    """For each pose time, whether a flagged message lies within `tolerance` seconds of it."""
    if len(flagged) == 0:
        return np.zeros(len(times), bool)
    flagged = np.sort(flagged)
    i = np.searchsorted(flagged, times)
    left = flagged[np.clip(i - 1, 0, len(flagged) - 1)]
    right = flagged[np.clip(i, 0, len(flagged) - 1)]
    return np.minimum(np.abs(times - left), np.abs(right - times)) <= tolerance


def _starts_past(point: np.ndarray, segment: np.ndarray, within: float) -> bool:
    """Whether `point` lies past the segment A→B (on its left, the side a lap starts on), at most `within` from it."""
    a, b = segment
    ab, ap = b - a, np.asarray(point, np.float64) - a
    along = np.clip(np.dot(ap, ab) / np.dot(ab, ab), 0.0, 1.0)
    return bool(side(point, segment) > 0.0 and np.linalg.norm(ap - along * ab) <= within)


def segment_laps(log: RunLog, start_finish: np.ndarray | None = None, line: np.ndarray | None = None, *,
                 start_within: float = START_WITHIN) -> list[Lap]:
    """Laps of `log`; the segment and line default to the log's "rtrrl_track" metadata. The first lap is complete
    only when the first pose lies at most `start_within` metres past the segment (see the module docstring)."""
    poses = log.poses
    if len(poses) == 0:
        if log.damage:  # nothing of the run survived: an error, not an empty table
            raise RunLogError(f"{log.path}: {log.damage}, before any pose on {log.topics.pose}: no laps readable")
        warnings.warn(f"{log.path}: no poses on {log.topics.pose}; no laps", stacklevel=2)
        return []
    track = log.track()
    start_finish = track.get("start_finish") if start_finish is None else np.asarray(start_finish, np.float64)
    if start_finish is None:
        raise RunLogError(f"{log.path}: no start/finish segment given and none in the log's metadata"
                          + (f" ({log.damage})" if log.damage else "") + "; give --start-finish AX AY BX BY")
    line = track.get("line") if line is None else line
    times = poses[:, 0]
    step = float(np.median(np.diff(times))) if len(times) > 1 else 0.0
    intervention_times = log.interventions[log.interventions[:, 1] > 0.5, 0]
    flagged = _flags_at(times, intervention_times, tolerance=max(step / 2.0, 1e-6))
    distances = ClosedPolyline(line).distances(poses[:, 1:3]) if line is not None else None

    counter, ends = LapCounter(start_finish), []
    for k in range(1, len(poses)):
        if counter.update(poses[k - 1, 1:3], poses[k, 1:3], skip=bool(flagged[k])):
            ends.append(k)
    bounds = [0, *ends]
    if not ends or ends[-1] < len(poses) - 1:
        bounds.append(len(poses) - 1)
    first_complete = _starts_past(poses[0, 1:3], start_finish, start_within)
    laps = []
    reward_t, reward_v = log.rewards[:, 0], log.rewards[:, 1]
    for index, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        first = a if index == 0 else a + 1  # a lap owns the poses after the previous lap's end, up to its own
        t0, t1 = times[a], times[b]
        in_lap = (reward_t >= t0) & (reward_t <= t1) if index == 0 else (reward_t > t0) & (reward_t <= t1)
        d = None if distances is None else distances[first : b + 1]
        laps.append(Lap(
            index=index, start_time=float(t0), end_time=float(t1), duration=float(t1 - t0),
            reward=float(np.sum(reward_v[in_lap])) if log.has_rewards() else None,
            interventions=int(np.sum(flagged[first : b + 1])),
            mean_distance=None if d is None else float(np.mean(d)),
            max_distance=None if d is None else float(np.max(d)), poses=int(b + 1 - first),
            complete=index < len(ends) and (index > 0 or first_complete),
        ))
    return laps


def _cell(value: float | None, width: int, digits: int) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:{width}.{digits}f}"


def format_table(laps: list[Lap]) -> str:
    """The lap table; start and end in seconds since the first pose (a real bag's log times are ~1.7e9 s)."""
    t0 = laps[0].start_time if laps else 0.0
    rows = [f"times in s since the first pose, at log time {t0:.3f} s",
            "lap  start [s]    end [s]  duration [s]     reward  interventions  mean dist [m]  max dist [m]  complete"]
    for lap in laps:
        rows.append(f"{lap.index:3d} {lap.start_time - t0:10.2f} {lap.end_time - t0:10.2f} {lap.duration:13.2f}"
                    f" {_cell(lap.reward, 10, 1)} {lap.interventions:14d} {_cell(lap.mean_distance, 14, 3)}"
                    f" {_cell(lap.max_distance, 13, 3)}  {lap.complete}")
    return "\n".join(rows)


def _finite(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def json_rows(laps: list[Lap]) -> str:
    """Strict JSON: a value that is not finite (NaN rewards in the log, say) is null."""
    return json.dumps([{k: _finite(v) for k, v in asdict(lap).items()} for lap in laps], indent=1, allow_nan=False)


def read_line(path: Path) -> np.ndarray:
    """The line's key points (N, 2) from a CSV of x,y rows (further columns are ignored); errors name the file."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file: the row count below says it
            points = np.loadtxt(path, delimiter=",", ndmin=2)
    except FileNotFoundError:
        raise ValueError(f"{path}: line file not found") from None
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a CSV of x,y key points ({err})") from None
    if points.shape[1] < 2 or len(points) < 3:
        raise ValueError(f"{path}: {len(points)} row(s) of {points.shape[1]} column(s); expected at least 3 rows "
                         "of x,y key points")
    if not np.isfinite(points[:, :2]).all():
        raise ValueError(f"{path}: non-finite key points; expected finite x,y")
    return points[:, :2]


def _types_epilog() -> str:
    accepted = {"--pose-topic": POSE_TYPES, "--reward-topic": SCALAR_TYPES["reward"],
                "--intervention-topic": SCALAR_TYPES["intervention"]}
    indent = "\n" + " " * 24
    return "message types accepted:\n" + "\n".join(f"  {option:22s}{indent.join(types)}"
                                                   for option, types in accepted.items())


def _parser() -> argparse.ArgumentParser:
    defaults = Topics()
    parser = argparse.ArgumentParser(
        prog="python -m rtrrl.logs.laps", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_types_epilog())
    parser.add_argument("log", type=Path, help="MCAP file, or rosbag2 folder (metadata.yaml + .mcap files)")
    parser.add_argument("--start-finish", type=float, nargs=4, metavar=("AX", "AY", "BX", "BY"),
                        help="segment A→B, driven across from its right to its left (default: from the log)")
    parser.add_argument("--line", type=Path, help="CSV of the line's key points x,y (default: from the log)")
    parser.add_argument("--pose-topic", default=defaults.pose,
                        help="the car's pose, any type listed below (default: %(default)s)")
    parser.add_argument("--child-frame", default="base_link",
                        help=f"for a {TF} pose topic (/tf): the frame whose transform is the car's pose "
                             "(default: %(default)s)")
    parser.add_argument("--reward-topic", default=defaults.reward,
                        help="per-step reward, summed per lap; optional (default: %(default)s)")
    parser.add_argument("--intervention-topic", default=defaults.intervention,
                        help="operator interventions; optional (default: %(default)s)")
    parser.add_argument("--start-within", type=float, default=START_WITHIN, metavar="M",
                        help="the first lap is complete when the first pose lies at most M metres past the "
                             "start/finish segment (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    return parser


def main(argv=None):
    args = _parser().parse_args(argv)
    if not args.log.exists():
        sys.exit(f"error: {args.log}: not found")
    topics = Topics(pose=args.pose_topic, reward=args.reward_topic, intervention=args.intervention_topic)
    segment = None if args.start_finish is None else np.asarray(args.start_finish).reshape(2, 2)
    try:
        line = None if args.line is None else read_line(args.line)
        with warnings.catch_warnings():  # the damage is said once, below, not again in Python's warning format
            warnings.simplefilter("ignore", DamagedLogWarning)
            log = read_run_log(args.log, topics, args.child_frame)
        with warnings.catch_warnings(record=True) as empty:
            warnings.simplefilter("always")
            laps = segment_laps(log, segment, line, start_within=args.start_within)
    except ValueError as err:  # RunLogError, a bad --line
        sys.exit(f"error: {err}")
    if not laps:  # an intact log without a pose: no table to show
        sys.exit(f"error: {empty[0].message if empty else f'{args.log}: no laps'}")
    print(json_rows(laps) if args.json else format_table(laps))
    if log.damage:
        print(f"warning: {args.log}: {log.damage}; the laps up to the damage are shown", file=sys.stderr)


if __name__ == "__main__":
    main()
