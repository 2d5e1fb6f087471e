"""Where a CarRacing car drives relative to the centreline: bias on straights, cutting in corners.

    python -m rtrrl.envs.centreline --eval X.json --trajectories X.npz    # what experiments/evaluate.py wrote

For each step the signed lateral offset ℓ± of the car from the centreline segment at its nearest keypoint
(> 0: left of the driving direction), and the track's turn there: the heading change θ over the 3 keypoints
before and after (> 0: a left turn). Steps with |θ| < `STRAIGHT_RAD` count as straight. A car that cuts corners
sits on the inside: ℓ± > 0 in left turns, < 0 in right turns. The centreline penalty charges the distance to
the nearest keypoint, ≈ |ℓ±| plus an along-track part below half a segment.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

STRAIGHT_RAD = 0.05  # |heading change over ±3 keypoints| below this: a straight
TURN_SPAN = 3


def offsets_and_turns(keypoints: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ℓ± (T,), θ (T,)) for car positions xy (T, 2) on the closed centreline `keypoints` (N, 2)."""
    kp, xy = np.asarray(keypoints, np.float64), np.asarray(xy, np.float64)
    n = len(kp)
    nearest = np.argmin(np.linalg.norm(kp[None, :, :] - xy[:, None, :], axis=2), axis=1)
    tangent = kp[(nearest + 1) % n] - kp[nearest]
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    rel = xy - kp[nearest]
    offset = tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]
    ahead = kp[(nearest + TURN_SPAN) % n] - kp[nearest]
    behind = kp[nearest] - kp[(nearest - TURN_SPAN) % n]
    turn = np.arctan2(behind[:, 0] * ahead[:, 1] - behind[:, 1] * ahead[:, 0], np.sum(behind * ahead, axis=1))
    return offset, turn


def corner_split(keypoints: np.ndarray, xy: np.ndarray) -> dict:
    """Mean |ℓ±| overall; on straights the share of steps, the mean ℓ± (a bias) and mean |ℓ±| (a wobble); the
    mean ℓ± in left and in right turns."""
    offset, turn = offsets_and_turns(keypoints, xy)
    straight, left, right = np.abs(turn) < STRAIGHT_RAD, turn >= STRAIGHT_RAD, turn <= -STRAIGHT_RAD
    mean = lambda values: float(np.mean(values)) if len(values) else float("nan")
    return {"mean_abs_offset": mean(np.abs(offset)), "straight_fraction": mean(straight),
            "straight_offset": mean(offset[straight]), "straight_abs_offset": mean(np.abs(offset[straight])),
            "left_turn_offset": mean(offset[left]), "right_turn_offset": mean(offset[right])}


def main(argv=None):
    from rtrrl.envs.carracing import make_carracing, track_keypoints

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--eval", required=True, help="experiments/evaluate.py --out JSON (the episodes' tracks)")
    parser.add_argument("--trajectories", required=True, help="experiments/evaluate.py --trajectories NPZ")
    args = parser.parse_args(argv)
    episodes = json.load(open(args.eval))["episodes"]
    traces = np.load(args.trajectories)
    env = make_carracing()
    print("| track | mean |ℓ| | straight: share, mean ℓ (bias), mean |ℓ| | left turns: mean ℓ | right turns: mean ℓ |")
    print("|---|---|---|---|---|")
    for i, episode in enumerate(episodes):
        env.reset(seed=episode["seed"])
        row = corner_split(track_keypoints(env), traces[f"episode_{i}"][:, :2])
        print(f"| {episode['seed']} | {row['mean_abs_offset']:.2f} | {row['straight_fraction']:.2f}, "
              f"{row['straight_offset']:+.2f}, {row['straight_abs_offset']:.2f} | {row['left_turn_offset']:+.2f} | "
              f"{row['right_turn_offset']:+.2f} |")
    env.close()


if __name__ == "__main__":
    main()
