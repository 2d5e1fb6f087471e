"""experiments/studies/linear_probe.py: its labels of the car's pose and its out-of-sample R²."""

import numpy as np

from experiments.studies import linear_probe
from rtrrl.envs.carracing import make_carracing, track_keypoints


def test_the_ridge_r2_is_near_1_for_a_linear_label_and_near_0_for_noise():
    rng = np.random.default_rng(0)
    x, w = rng.normal(size=(400, 5)), rng.normal(size=5)
    y = x @ w + 0.01 * rng.normal(size=400)
    assert linear_probe.ridge_r2(x[:300], y[:300], x[300:], y[300:], alpha=1e-4) > 0.99
    assert linear_probe.ridge_r2(x[:300], rng.normal(size=300), x[300:], rng.normal(size=100)) < 0.05


def test_the_car_starts_on_the_centreline_facing_along_it_and_steering_left_puts_it_left_of_the_line():
    env = make_carracing(0.1)
    env.reset(seed=10001)
    keypoints = track_keypoints(env)
    offset, heading = linear_probe.pose_labels(env, keypoints)
    assert abs(offset) < 0.5 and abs(heading) < 0.1
    for t in range(80):  # gas, then hard left (CarRacing's steer −1)
        _, _, _, _, _ = env.step(np.array([-1.0 if t > 40 else 0.0, 0.5, 0.0]))
    offset, heading = linear_probe.pose_labels(env, keypoints)
    env.close()
    assert offset > 0.5 and heading < -0.1  # left of the line, which now runs to the car's right
