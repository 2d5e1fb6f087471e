"""The LineTracking simulator: laps, reward, interventions, steering shift, camera geometry, sun, dataset files."""

import numpy as np
import pytest

from rtrrl.data.checked_npz import DemoFormatError
from rtrrl.data.mmdvs import load_dataset, load_frame, write_frame
from rtrrl.envs.line_drivers import STYLES, make_driver
from rtrrl.envs.line_tracking import (
    CRUISE_SPEED,
    FRAME_SHAPE,
    LAYOUTS,
    LineTracking,
    LineTrackingConfig,
    SunConfig,
    layout_line,
    make_linetracking,
)
from rtrrl.geometry import LapCounter, wrap_angle


def drive(env, driver, laps: int, limit: int = 20_000):
    """Drive `laps` laps; per lap (steps, return, interventions, distance travelled, infos)."""
    env.reset(seed=0)
    driver.reset(env)
    out, steps, ret, travelled, infos = [], 0, 0.0, 0.0, []
    while len(out) < laps and steps < limit:
        _, reward, _, truncated, info = env.step(driver(env))
        steps, ret = steps + 1, ret + reward
        travelled += info["speed"] * env.unwrapped.config.dt
        infos.append(info)
        if truncated:
            out.append({"steps": len(infos), "return": ret, "interventions": info["interventions"],
                        "travelled": travelled, "finished": info["lap_finished"], "infos": infos})
            ret, travelled, infos = 0.0, 0.0, []
            env.reset()
    return out


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_layouts_are_drivable_closed_curves(layout):
    line = layout_line(layout)
    turning_radius = LineTrackingConfig().car.wheelbase / np.tan(LineTrackingConfig().car.max_steer)
    dh = np.diff(np.unwrap(np.r_[line.headings, line.headings[0]]))
    assert np.all(dh > 0), "the line turns counter-clockwise everywhere (it is convex)"
    assert np.min(line.lengths / dh) > turning_radius
    assert 10.0 < line.length < 20.0


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_a_scripted_driver_completes_laps_whose_length_is_the_line_length(layout):
    env = make_linetracking(LineTrackingConfig(layout=layout))
    laps = drive(env, make_driver("steady", 0), laps=2)
    length = env.unwrapped.line.length
    for lap in laps:
        assert lap["finished"] and lap["interventions"] == 0
        assert lap["travelled"] == pytest.approx(length, rel=0.08)
    assert [lap["infos"][-1]["laps"] for lap in laps] == [1, 2]


def test_reward_is_the_weighted_slack_sum_of_independently_computed_errors():
    env = LineTracking(LineTrackingConfig())
    env.reset(seed=0)
    cfg = env.config.reward
    rng = np.random.default_rng(0)
    previous_steer = 0.0
    points = env.line.points
    for _ in range(150):
        _, reward, _, _, info = env.step(np.array([rng.uniform(-0.3, 0.3), 0.5, 0.0]))
        p = np.array([info["x"], info["y"]])
        # brute-force distance to every segment of the closed polyline
        a, b = points, np.roll(points, -1, axis=0)
        t = np.clip(np.sum((p - a) * (b - a), 1) / np.sum((b - a) ** 2, 1), 0, 1)
        seg_d = np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)
        k = int(np.argmin(seg_d))
        heading = np.arctan2(*(b[k] - a[k])[::-1])
        steer_rate = (info["steer"] - previous_steer) / env.config.dt
        previous_steer = info["steer"]
        expected = (cfg.q_distance * (cfg.slack_distance - seg_d[k]) + cfg.q_heading * (
            cfg.slack_heading - abs(wrap_angle(info["yaw"] - heading))) + cfg.q_steer_rate * (
            cfg.slack_steer_rate - abs(steer_rate)))
        assert info["distance"] == pytest.approx(seg_d[k], abs=1e-9)
        assert reward == pytest.approx(expected, abs=1e-6)


def test_the_policy_steers_and_the_car_holds_the_cruise_speed():
    """`make_linetracking`'s action is the steering alone; the car gets the cruise throttle and no brake, and from
    rest it settles at CRUISE_SPEED (v̇ = a_max · throttle − drag · v)."""
    env = make_linetracking(LineTrackingConfig(d_max=100.0))  # no intervention puts the car back at rest
    assert env.action_space.shape == (1,)
    env.reset(seed=0)
    for _ in range(500):  # 5 s: more than 7 time constants 1 / drag
        _, _, _, _, info = env.step(np.array([0.02]))
    assert info["action"] == pytest.approx([0.02, 0.5, 0.0])
    assert info["speed"] == pytest.approx(CRUISE_SPEED, rel=1e-3)


def test_leaving_the_line_triggers_a_counted_intervention_that_puts_the_car_back():
    env = LineTracking(LineTrackingConfig(d_max=0.2))
    env.reset(seed=0)
    interventions = 0
    for _ in range(600):  # steer hard right on a counter-clockwise line: the car leaves it
        _, _, _, _, info = env.step(np.array([-1.0, 0.6, 0.0]))
        if info["intervention"]:
            interventions += 1
            x, y, yaw = env.unwrapped.pose()
            nearest = env.line.nearest((x, y))
            assert nearest.distance < 1e-6, "put back on the line"
            assert abs(wrap_angle(yaw - nearest.heading)) < 0.05, "aligned with it, for a clear view"
            assert env.unwrapped.v == 0.0
        else:
            assert info["distance"] <= 0.2
        assert info["interventions"] == interventions
    assert interventions >= 2


def test_steering_shift_of_a_tenth_radian_starts_after_n_steps():
    env = make_linetracking(LineTrackingConfig(), shift_rad=0.1, shift_after_steps=50)
    env.reset(seed=0)
    steer = []
    for _ in range(120):
        _, _, _, _, info = env.step(np.array([0.0]))
        steer.append(info["steer"])
    assert np.allclose(steer[:50], 0.0)
    assert steer[50] > 0.0 and steer[-1] == pytest.approx(0.1, abs=1e-4)
    assert 0.1 / env.unwrapped.config.car.max_steer == pytest.approx(0.385, abs=0.01)  # ≈ 19 % of the range


def test_camera_sees_the_point_straight_ahead_in_the_middle_column():
    env = LineTracking(LineTrackingConfig())
    cam, (h, w) = env.camera, FRAME_SHAPE
    x, y, yaw = 0.3, -0.2, 0.7
    to_texture = np.linalg.inv(cam.T)
    H = cam.homography(x, y, yaw)
    for ahead, side in [(0.4, 0.0), (0.4, 0.1), (0.25, -0.05)]:
        world = np.array([x + (0.25 + ahead) * np.cos(yaw) - side * np.sin(yaw),
                          y + (0.25 + ahead) * np.sin(yaw) + side * np.cos(yaw), 1.0])
        u, v, s = H @ (to_texture @ world)
        u, v = u / s, v / s
        assert 0 <= v < h and 0 <= u < w
        if side == 0.0:
            assert u == pytest.approx((w - 1) / 2, abs=1e-6)
        else:
            assert (u < (w - 1) / 2) == (side > 0), "points to the left appear left in the image"
    near, far = (H @ (to_texture @ np.array([x + d * np.cos(yaw), y + d * np.sin(yaw), 1.0])) for d in (0.5, 0.8))
    assert near[1] / near[2] > far[1] / far[2], "farther points appear higher in the image"


def test_observations_are_binary_event_frames_and_sun_adds_events():
    counts = {}
    for sun in (False, True):
        env = LineTracking(LineTrackingConfig(sun=SunConfig(enabled=sun)))
        assert env.observation_space.shape == (64, 128, 2)
        obs, _ = env.reset(seed=0)
        total = 0
        for _ in range(100):
            obs, *_ = env.step(np.array([0.1, 0.4, 0.0]))
            assert obs.dtype == np.uint8 and obs.shape == (64, 128, 2) and set(np.unique(obs)) <= {0, 1}
            total += int(obs.sum())
        counts[sun] = total
    assert counts[True] > 1.5 * counts[False]


def test_lap_counter_needs_a_forward_crossing_and_undoes_backward_ones():
    segment = np.array([[0.0, 1.0], [0.0, -1.0]])  # A→B points down: driving direction +x
    counter = LapCounter(segment)
    assert counter.update((-0.1, 0.0), (0.1, 0.0))  # forward: a lap
    assert not counter.update((0.1, 0.0), (-0.1, 0.0))  # backward
    assert not counter.update((-0.1, 0.0), (0.1, 0.0))  # forward again only undoes it
    assert counter.update((-0.1, 0.5), (0.1, 0.5)) and counter.laps == 2
    assert not counter.update((-0.1, 2.0), (0.1, 2.0)), "passing beside the segment is no crossing"
    assert not counter.update((-0.1, 0.0), (0.1, 0.0), skip=True)


def test_dataset_files_round_trip_and_bad_files_name_the_file_and_field(tmp_path):
    rng = np.random.default_rng(0)
    session = tmp_path / "session_000"
    session.mkdir()
    frames = (rng.random((5, 64, 128, 2)) < 0.05).astype(np.uint8)
    actions = rng.uniform(0, 1, (5, 3)).astype(np.float32)
    for i in (3, 0, 4, 1, 2):  # written out of order: read back by frame number
        write_frame(session, i, frames[i], actions[i])
    with np.load(session / "frame_0000000.npz") as f:
        assert f["data"].shape == (2, 64, 128) and f["filtered_owp_mask"].shape == (64, 128)
    ((obs, act),) = load_dataset(tmp_path)
    assert np.array_equal(obs, frames) and np.allclose(act, actions)

    bad = session / "frame_0000005.npz"
    np.savez(bad, data=np.zeros((64, 64, 2), np.uint8), filtered_owp_mask=np.zeros((64, 128), bool), action=np.zeros(3))
    with pytest.raises(DemoFormatError, match=r"frame_0000005\.npz: field 'data' has shape \(64, 64, 2\)"):
        load_dataset(tmp_path)
    np.savez(bad, data=np.zeros((2, 64, 128), np.uint8), filtered_owp_mask=np.zeros((64, 128), bool))
    with pytest.raises(DemoFormatError, match=r"frame_0000005\.npz: field 'action' is missing"):
        load_frame(bad)
    np.savez(bad, data=np.full((2, 64, 128), -1, np.int8), filtered_owp_mask=np.zeros((64, 128), bool),
             action=np.zeros(3))
    with pytest.raises(DemoFormatError, match=r"frame_0000005\.npz: field 'data' has values down to -1, expected ≥ 0"):
        load_frame(bad)


@pytest.mark.parametrize("style", sorted(STYLES))
def test_every_driver_style_is_a_non_expert_that_still_finishes_laps(style):
    env = make_linetracking(LineTrackingConfig(layout="bean"))
    (lap,) = drive(env, make_driver(style, 1), laps=1)
    distances = np.array([i["distance"] for i in lap["infos"]])
    assert lap["finished"] and lap["interventions"] == 0
    assert 0.01 < distances.mean() < 0.1, "imperfect: off the line by cm, not mm"
