"""The pedal-scaling diagnostic scales what reaches the car, and its table counts what less gas wins."""


import numpy as np
import pytest

from experiments.studies import pedal_scaling
from rtrrl.envs.carracing import make_carracing  # noqa: E402


def speed_after_full_gas(scale: float, steps: int = 60) -> float:
    env = pedal_scaling.GasScale(make_carracing(0.1), scale)
    env.reset(seed=3)
    for _ in range(steps):
        _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0]))
    speed = float(np.linalg.norm(env.unwrapped.car.hull.linearVelocity))
    env.close()
    assert info["action"][1] == pytest.approx(min(scale, 1.0))  # what the car received, after the box
    return speed


def test_the_car_receives_the_scaled_gas_and_drives_slower_with_less():
    none, half, full = (speed_after_full_gas(c) for c in (0.0, 0.5, 1.0))
    assert none < 0.5 and 5.0 < half < full


def test_the_table_rescores_each_scale_and_counts_the_episodes_that_less_gas_wins():
    ep = lambda ret, std: {"return": ret, "return_standard": std, "mean_speed": 30.0, "off_road_fraction": 0.0}
    runs = [{"cell": "lru", "episodes": {"0.5": [ep(100.0, 300.0), ep(-50.0, 150.0)],
                                         "1.0": [ep(0.0, 400.0), ep(50.0, 450.0)]}}]
    lines = pedal_scaling.table(runs, [0.5, 1.0], 0.1)
    half, full = lines[2].split(" | "), lines[3].split(" | ")
    assert half[2:5] == ["25.0", "-175.0", "125.0"]  # medians at k = 0.1 and (rescored) k = 0.2, 0.05
    assert half[-3] == "1 of 2" and full[-3] == "" and full[2] == "25.0" and full[-1] == "0% |"
