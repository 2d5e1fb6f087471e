"""RTRRL fine-tuning improves a policy cloned from a deliberately weak controller (masked Pendulum-v1).

One seed's gain is noisy (the evaluation is deterministic, but which way the last updates push decides a
few tens of return), so the test asserts over three seeds: the mean gain is clearly positive and at most one
seed gets worse. The budget is the study's full one (`python experiments/studies/pendulum.py --seeds 0 1 2`); over
seeds 0–7 every gain was positive (+23 … +184).
"""


import numpy as np
import pytest

from rtrrl.train.pendulum_study import PendulumStudy, clone_and_fine_tune, study_agent_config


@pytest.mark.slow
def test_rtrrl_improves_a_cloned_timid_swinger():
    study = PendulumStudy(cell="lru")
    results = [clone_and_fine_tune(study, study_agent_config(study.steps), seed) for seed in range(3)]
    gains = np.array([r.gain for r in results])
    print("cloned", [round(r.cloned) for r in results], "fine-tuned", [round(r.fine_tuned) for r in results])
    assert all(r.skipped == 0 for r in results)
    assert gains.mean() >= 30.0
    assert np.sum(gains > 0) >= 2


def test_study_command_defaults_are_the_recipe():
    from experiments.studies.pendulum import parse_args

    assert parse_args([]).config == study_agent_config(40_000)
    assert parse_args(["--steps", "30000"]).config == study_agent_config(30_000)
    assert parse_args(["--delay-steps", "5000"]).config == study_agent_config(40_000, delay_steps=5000)
