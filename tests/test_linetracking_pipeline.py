"""LineTracking end to end with the experiment commands: MMDVS-LF demos → BC on event frames → evaluation →
RTRRL fine-tuning killed with SIGKILL and resumed; every run's MCAP log read back."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from experiments import demos as demos_cmd
from experiments import evaluate as evaluate_cmd
from experiments import pretrain as pretrain_cmd
from rtrrl.checkpoint import load_model
from rtrrl.data.mmdvs import load_dataset
from rtrrl.logs.laps import segment_laps
from rtrrl.logs.reader import DamagedLogWarning, read_run_log

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"


@pytest.mark.slow
def test_linetracking_demos_pretrain_evaluate_finetune_with_a_killed_run(tmp_path):
    demos = tmp_path / "demos"
    demos_cmd.main(["--task", "linetracking", "--out", str(demos), "--episodes", "2", "--frames", "120",
                    "--styles", "steady", "wobbly", "--layouts", "oval", "--event-frame-every", "4"])
    sessions = load_dataset(demos)
    assert [s[0].shape for s in sessions] == [(120, 64, 128, 2)] * 2
    assert all(s[0].sum() > 0 and np.all(s[1][:, 1] >= 0) for s in sessions)
    demo_log = read_run_log(demos / "session_000" / "log.mcap")
    assert len(demo_log.poses) == 120 and demo_log.event_frames == 30
    assert json.loads((demos / "session_001" / "session.json").read_text())["driver"] == "wobbly"

    ckpt = tmp_path / "bc.eqx"
    pretrain_cmd.main(["--all-cores", "--task", "linetracking", "--demos", str(demos), "--cell", "lrcssm",
                       "--hidden", "8", "--latent", "8", "--epochs", "2", "--seq-len", "16", "--out", str(ckpt),
                       "--history", str(tmp_path / "history.json")])
    spec, model, _ = load_model(ckpt, expect={"cell": "lrcssm", "obs_shape": (64, 128, 2)})
    assert spec.obs_max == 1.0 and spec.action_scale == (1.0,)  # the policy steers; the car holds its speed
    assert all(np.isfinite(r["val_loss"]) for r in json.loads((tmp_path / "history.json").read_text()))

    evaluate_cmd.main(["--all-cores", "--task", "linetracking", "--checkpoint", str(ckpt),
                       "--out", str(tmp_path / "eval.json"), "--laps", "2", "--max-lap-steps", "60",
                       "--log", str(tmp_path / "eval.mcap"), "--trajectories", str(tmp_path / "traj.npz")])
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert [e["steps"] for e in ev["episodes"]] == [60, 60] and ev["episodes"][1]["seed"] is None
    assert np.load(tmp_path / "traj.npz")["episode_0"].shape == (60, 7)
    eval_log = read_run_log(tmp_path / "eval.mcap")
    assert len(eval_log.poses) == 120
    assert np.sum(eval_log.rewards[:, 1]) == pytest.approx(ev["total_return"], rel=1e-4)

    # a fine-tuning process killed (SIGKILL) during lap 1, then the same command again. Tiny rates: this tests
    # killing and resuming; at the paper's 1e-6 / 1e-5 this H-8 LrcSSM's parameters overflow within 3 laps of
    # 400 steps, which now stops the run (`RunDiverged`) instead of logging laps that are not a result
    run = tmp_path / "ft"
    cmd = [sys.executable, str(EXPERIMENTS / "finetune.py"), "--task", "linetracking", "--checkpoint", str(ckpt),
           "--out", str(run), "--laps", "3", "--max-lap-steps", "400", "--actor-lr", "1e-9", "--critic-lr", "1e-8",
           "--summary", str(tmp_path / "ft.json")]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    laps_file, deadline = run / "laps.jsonl", time.time() + 300
    while not (laps_file.exists() and laps_file.read_text().count("\n") >= 1) and time.time() < deadline:
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = [json.loads(line) for line in laps_file.read_text().splitlines()]
    assert 1 <= len(finished) < 3
    with pytest.warns(DamagedLogWarning, match="log.mcap"):
        crashed = read_run_log(run / "log.mcap")  # no footer: the killed process never closed it
    assert len(crashed.poses) >= 400 * len(finished) - 200  # all but the open chunk survived

    resumed = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    laps = [json.loads(line) for line in laps_file.read_text().splitlines()]
    assert [lap["lap"] for lap in laps] == [0, 1, 2] and laps[: len(finished)] == finished
    assert all(lap["steps"] == 400 and np.isfinite(lap["return"]) for lap in laps)
    resumed = read_run_log(run / f"log.from-lap-{len(finished):03d}.mcap")
    assert resumed.damage is None
    assert len(resumed.poses) == 400 * (3 - len(finished))
    assert np.sum(resumed.rewards[:, 1]) == pytest.approx(sum(lap["return"] for lap in laps[len(finished):]), rel=1e-4)
    assert resumed.metadata["rtrrl_run"]["cell"] == "lrcssm"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        segment_laps(resumed)  # an intact log segments without a warning
    load_model(run / "actor.eqx", expect={"cell": "lrcssm"})

    table = subprocess.run([sys.executable, "-m", "rtrrl.logs.laps", str(run / "log.mcap")], env=env,
                           capture_output=True, text=True, check=True)
    header, columns = table.stdout.splitlines()[:2]  # the first pose's log time, then the table
    assert (header.startswith("times in s since the first pose") and columns.startswith("lap")
            and "damaged" in table.stderr)
