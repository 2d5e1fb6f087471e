"""The centreline diagnostics: signed offsets and the turn at the nearest keypoint, split into straights and
corners, on a synthetic track and on the scripted driver (who cuts corners by design)."""

import json

import numpy as np

from rtrrl.envs.centreline import corner_split, main, offsets_and_turns


def stadium(step: float = 1.0, length: float = 40.0, radius: float = 10.0) -> np.ndarray:
    """Counter-clockwise stadium: two straights joined by left half-circles, keypoints every ≈ `step`."""
    straight = np.arange(0.0, length, step)
    arc = np.linspace(0.0, np.pi, int(np.pi * radius / step), endpoint=False)
    bottom = np.stack([straight, np.zeros_like(straight)], 1)
    right = np.stack([length + radius * np.sin(arc), radius - radius * np.cos(arc)], 1)
    top = np.stack([length - straight, np.full_like(straight, 2 * radius)], 1)
    left = np.stack([-radius * np.sin(arc), radius + radius * np.cos(arc)], 1)
    return np.concatenate([bottom, right, top, left])


def test_a_car_left_of_the_line_has_positive_offsets_and_the_turns_are_left():
    kp = stadium()
    xy = np.array([[20.0, 1.5], [20.0, -0.5], [20.0, 18.0]])  # bottom straight: left, right; top straight: left
    offset, turn = offsets_and_turns(kp, xy)
    np.testing.assert_allclose(offset, [1.5, -0.5, 2.0], atol=1e-9)
    assert np.all(np.abs(turn) < 0.05)
    corner = np.array([[40.0 + 8.0 * np.sin(1.0), 10.0 - 8.0 * np.cos(1.0)]])  # 2 inside the right-hand arc
    offset, turn = offsets_and_turns(kp, corner)
    assert turn[0] > 0.05 and 1.5 < offset[0] < 2.5  # inside a left turn: left of the line


def test_corner_split_separates_a_bias_on_straights_from_cutting_corners():
    """A car 0.5 right of the line on the straights and 2 inside the (left) arcs."""
    kp = stadium()
    turning = np.abs(offsets_and_turns(kp, kp)[1]) >= 0.05
    arc_centre = np.where(kp[:, :1] > 20.0, [[40.0, 10.0]], [[0.0, 10.0]])
    towards_centre = (arc_centre - kp) / np.linalg.norm(arc_centre - kp, axis=1, keepdims=True)
    right_of_line = np.where(kp[:, 1:] < 10.0, [[0.0, -1.0]], [[0.0, 1.0]])  # bottom runs +x, top runs −x
    car = kp + np.where(turning[:, None], 2.0 * towards_centre, 0.5 * right_of_line)
    row = corner_split(kp, car)
    assert -0.6 < row["straight_offset"] < -0.4
    assert 1.5 < row["left_turn_offset"] < 2.5 and np.isnan(row["right_turn_offset"])
    assert 0.3 < row["straight_fraction"] < 0.8


def test_the_command_prints_one_row_per_evaluation_track(tmp_path, capsys):
    from rtrrl.envs.carracing import car_position, make_carracing
    from rtrrl.envs.drivers import AverageHumanDriver

    env, driver = make_carracing(), AverageHumanDriver(seed=0)
    env.reset(seed=10001)
    driver.reset(env)
    xy = []
    for _ in range(300):
        env.step(driver(env))
        xy.append(car_position(env))
    env.close()
    (tmp_path / "eval.json").write_text(json.dumps({"episodes": [{"seed": 10001}]}))
    np.savez(tmp_path / "traj.npz", episode_0=np.concatenate([np.asarray(xy), np.zeros((300, 5))], axis=1))
    main(["--eval", str(tmp_path / "eval.json"), "--trajectories", str(tmp_path / "traj.npz")])
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 10001 |")]
    assert len(rows) == 1 and "nan" not in rows[0].split("|")[2]
