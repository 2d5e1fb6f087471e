"""A fine-tuning run killed with SIGKILL in the middle of a lap and rerun ends bit-identical to a run that was never
killed: the same lap summaries (returns, evaluations after each lap, TD statistics) and the same weights, for RTRRL
and PPO on CarRacing and LineTracking (tiny random models and short laps: this tests the resume, not learning)."""

import dataclasses
import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import pytest
import yaml

from experiments.stage import run_lap_stage
from rtrrl.checkpoint import save_model, weights_digest
from rtrrl.config import Params, load_params, params_to_dict
from rtrrl.model import ModelSpec
from rtrrl.stages import run_finetune
from rtrrl.tasks import TASKS
from rtrrl.train.lap_run import RunDiverged

ROOT = Path(__file__).resolve().parents[1]
LAPS = 3
#: (task, algo, params changes): RTRRL with AR(1) noise and the behaviour anchor (both carry state across steps)
CASES = [
    ("carracing", "rtrrl", {"finetune": {"noise_correlation": 0.5, "anchor": 0.3, "actor_lr": 1e-4,
                                         "critic_lr": 1e-3}}),
    ("carracing", "ppo", {"ppo": {"chunk": 16, "epochs": 2}}),
    ("linetracking", "rtrrl", {"finetune": {"noise_correlation": 0.5, "anchor": 0.3}}),
    ("linetracking", "ppo", {"ppo": {"chunk": 16, "epochs": 2}}),
]
SMALL = {"env": {"lap_steps": 60, "eval_tracks": [10001], "eval_every_lap": True},
         "finetune": {"laps": LAPS}, "linetracking": {"laps": LAPS, "max_lap_steps": 100}}


def merged(*parts: dict) -> dict:
    out = params_to_dict(Params())
    for part in parts:
        for section, values in part.items():
            out[section] = {**out[section], **values}
    return out


@pytest.fixture(scope="module")
def setups(tmp_path_factory):
    """Per case: (params file, checkpoint) of a tiny random model (H 8, latent 8)."""
    folder = tmp_path_factory.mktemp("resume")
    out = {}
    for task_name, algo, changes in CASES:
        task = TASKS[task_name]
        shape = (96, 96, 3) if task_name == "carracing" else (64, 128, 2)
        spec = ModelSpec("lru", 8, task.action_scale, shape, latent=8, obs_max=task.obs_max)
        model = spec.build(jax.random.PRNGKey(1))
        checkpoint = save_model(folder / f"{task_name}.eqx", spec, model, {"stage": "pretrain"})
        params = folder / f"{task_name}_{algo}.yaml"
        params.write_text(yaml.safe_dump(merged(SMALL, changes)))
        out[task_name, algo] = params, checkpoint
    return out


def untimed(folder: Path) -> list[dict]:
    laps = [json.loads(line) for line in (folder / "laps.jsonl").read_text().splitlines()]
    return [{k: v for k, v in lap.items() if k != "time" and not k.endswith("_seconds")} for lap in laps]


@pytest.mark.slow
def test_a_run_killed_mid_lap_and_rerun_is_bit_identical_to_one_never_killed(setups, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    killed, finished = {}, {}
    for task_name, algo, _ in CASES:  # all four side by side, each killed in the middle of a lap after lap 0
        params, checkpoint = setups[task_name, algo]
        out = tmp_path / f"{task_name}_{algo}"
        cmd = [sys.executable, str(ROOT / "experiments/finetune.py"), "--params", str(params), "--task", task_name,
               "--algo", algo, "--checkpoint", str(checkpoint), "--out", str(out), "--all-cores"]
        killed[task_name, algo] = out, subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while len(finished) < len(killed):  # each killed once lap 0 is committed: in the middle of a later lap
        for key, (out, proc) in killed.items():
            laps_file = out / "laps.jsonl"
            if key in finished:
                continue
            if not (laps_file.exists() and laps_file.read_text().count("\n") >= 1):
                assert proc.poll() is None, f"{key} ended before it could be killed: {proc.stderr.read()[-2000:]}"
                continue
            time.sleep(0.02)
            assert proc.poll() is None, f"{key} finished before it could be killed"
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            finished[key] = laps_file.read_text().count("\n")
            assert 1 <= finished[key] < LAPS, key
        assert time.time() < deadline
        time.sleep(0.005)

    for (task_name, algo), (out, _) in killed.items():
        params, checkpoint = setups[task_name, algo]
        p, task = load_params(params), TASKS[task_name]
        stage = "ppo" if algo == "ppo" else "finetune"
        straight = tmp_path / f"{task_name}_{algo}_straight"
        run_finetune(p, task, None, 0, stage=stage, checkpoint=checkpoint, out=straight, progress=False)
        run_finetune(p, task, None, 0, stage=stage, checkpoint=checkpoint, out=out, progress=False)  # the rerun
        assert untimed(out) == untimed(straight), (task_name, algo)
        assert weights_digest(out / "actor.eqx") == weights_digest(straight / "actor.eqx"), (task_name, algo)
        assert weights_digest(out / "actor.eqx") != weights_digest(checkpoint)  # it learned
        if task_name == "carracing":  # RTRRL's mode is evaluated after every lap; PPO's after its laps only
            assert [len(lap.get("eval_returns", [])) for lap in untimed(out)] == [algo == "rtrrl"] * LAPS
        if task_name == "linetracking":  # the rerun logs to a file of its own
            assert (out / f"log.from-lap-{finished[task_name, algo]:03d}.mcap").exists()


def test_the_simulator_goes_on_from_its_saved_state_exactly():
    """LineTracking's `get_state`/`set_state`: a copy restored mid-drive steps exactly as the original."""
    import numpy as np

    from rtrrl.envs.line_tracking import LineTracking, LineTrackingConfig, SunConfig

    a = LineTracking(LineTrackingConfig(sun=SunConfig(enabled=True)))
    a.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a.step(np.array([rng.uniform(-1, 1), 0.8, 0.0]))
    b = LineTracking(LineTrackingConfig(sun=SunConfig(enabled=True)))
    b.reset(seed=9)
    first = b.set_state(a.get_state())
    assert np.array_equal(first, a._frame)
    for _ in range(30):
        action = np.array([rng.uniform(-1, 1), 0.8, 0.0])
        (obs_a, r_a, *_, info_a), (obs_b, r_b, *_, info_b) = a.step(action), b.step(action)
        assert np.array_equal(obs_a, obs_b) and r_a == r_b
        assert [info_a[k] for k in ("x", "y", "time", "laps")] == [info_b[k] for k in ("x", "y", "time", "laps")]


def test_a_damaged_lap_checkpoint_is_one_error_naming_the_run_folder(tmp_path, setups):
    from rtrrl.checkpoint import CheckpointError

    params, checkpoint = setups["carracing", "ppo"]
    p = load_params(params)
    p = dataclasses.replace(p, finetune=dataclasses.replace(p.finetune, laps=1))
    run = functools.partial(run_finetune, p, TASKS["carracing"], None, 0, stage="ppo", checkpoint=checkpoint,
                            out=tmp_path / "run", progress=False)
    run()
    state = tmp_path / "run" / "state.npz"
    state.write_bytes(state.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="lap checkpoint cannot be read"):
        run()


def test_the_shift_stage_goes_on_from_the_fine_tuning_run_as_if_it_drove_those_laps_itself(setups, tmp_path):
    """CarRacing's shift (after fine-tuning's laps) copies fine-tuning's laps, evaluated after every lap, and drives
    only the shifted ones: the same laps and weights as the shift stage driving all of them; a recipe that differs
    (another actor rate) is driven from the start."""
    params, checkpoint = setups["carracing", "rtrrl"]
    settings = yaml.safe_load(params.read_text())
    settings["shift"] = {"delta": 0.2, "after_steps": LAPS * settings["env"]["lap_steps"], "laps": LAPS + 2}
    p, task = load_params_text(tmp_path, settings), TASKS["carracing"]
    run = functools.partial(run_finetune, p, task, None, 0, checkpoint=checkpoint, progress=False)
    run(stage="finetune", out=tmp_path / "finetune")
    driven = []
    run(stage="shift", out=tmp_path / "continued", continues=tmp_path / "finetune", on_lap=driven.append)
    run(stage="shift", out=tmp_path / "straight")
    assert [lap["lap"] for lap in driven] == [LAPS, LAPS + 1]  # only the shifted laps were driven
    assert untimed(tmp_path / "continued") == untimed(tmp_path / "straight")
    assert [lap["steering_shifted"] > 0 for lap in untimed(tmp_path / "straight")] == [False] * LAPS + [True] * 2
    assert weights_digest(tmp_path / "continued/actor.eqx") == weights_digest(tmp_path / "straight/actor.eqx")

    other = dataclasses.replace(p, finetune=dataclasses.replace(p.finetune, actor_lr=2 * p.finetune.actor_lr))
    driven.clear()
    run_finetune(other, task, None, 0, stage="shift", checkpoint=checkpoint, progress=False,
                 out=tmp_path / "other", continues=tmp_path / "finetune", on_lap=driven.append)
    assert len(driven) == LAPS + 2


def load_params_text(folder: Path, settings: dict) -> Params:
    path = folder / "params.yaml"
    path.write_text(yaml.safe_dump(settings))
    return load_params(path)


def test_a_fine_tuning_stage_that_diverges_records_its_good_laps_and_keeps_the_last_good_actor(setups, tmp_path,
                                                                                               monkeypatch):
    """A recipe whose run diverges is a result of the pipeline, not its failure: the stage's summary says so, with
    the laps before, and OUT/actor.eqx is the actor after the last good lap (here lap 0 diverges: the clone's)."""
    params, checkpoint = setups["carracing", "rtrrl"]
    settings = yaml.safe_load(params.read_text())
    settings["finetune"] = {**settings["finetune"], "critic_lr": 1e4, "actor_lr": 1.0}
    p, task = load_params_text(tmp_path, settings), TASKS["carracing"]
    monkeypatch.chdir(tmp_path)
    target = task.outputs.checkpoint("lru", 0)
    target.parent.mkdir(parents=True)
    shutil.copy(checkpoint, target)
    result = run_lap_stage(p, task, "lru", 0, "finetune", summary=tmp_path / "summary.json")
    assert result["diverged"].startswith("lap 0 diverged") and result["laps"] == []
    assert json.loads((tmp_path / "summary.json").read_text()) == result
    actor = task.outputs.run("finetune", "lru", 0) / "actor.eqx"
    assert weights_digest(actor) == weights_digest(checkpoint)
    with pytest.raises(RunDiverged):  # the studies' call still sees the divergence
        run_finetune(p, task, "lru", 0, out=tmp_path / "again", progress=False)
