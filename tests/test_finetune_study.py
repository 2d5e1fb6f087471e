"""experiments/finetune_study.py: clones fine-tuned and evaluated before/after, per-run files, resume, one recipe."""

import json
import sys
from pathlib import Path

import jax
import pytest

from rtrrl.checkpoint import save_model
from rtrrl.model import ModelSpec
from rtrrl.policy import action_scale
from rtrrl.tasks import TASKS

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import finetune_study  # noqa: E402


def test_the_study_fine_tunes_every_clone_writes_its_table_resumes_and_refuses_another_recipe(tmp_path, capsys):
    task = TASKS["carracing"]
    spec = ModelSpec("lru", 4, action_scale(task.action_low, task.action_high), (96, 96, 3))
    for seed in (0, 1):
        save_model(tmp_path / "ckpt" / f"lru_{seed}.eqx", spec, spec.build(jax.random.PRNGKey(seed)))
    argv = ["--cells", "lru", "--checkpoints", str(tmp_path / "ckpt"), "--out", str(tmp_path / "out"),
            "--jobs", "1", "--profile", "capped_shaped", "--set", "env.lap_steps=6", "--set", "env.eval_tracks=[10001]",
            "--set", "finetune.laps=2", "--set", "finetune.delay_steps=0"]
    finetune_study.main([*argv, "--seeds", "0"])
    first = json.loads((tmp_path / "out" / "runs" / "lru_0.json").read_text())
    capsys.readouterr()
    finetune_study.main([*argv, "--seeds", "0", "1"])  # resumes: only the seed not run yet
    assert "(1 runs, 1 jobs)" in capsys.readouterr().out
    runs = {s: json.loads((tmp_path / "out" / "runs" / f"lru_{s}.json").read_text()) for s in (0, 1)}
    assert runs[0] == first
    for run in runs.values():
        assert len(run["before"]) == len(run["after"]) == 1 and [lap["lap"] for lap in run["laps"]] == [0, 1]
        assert run["before"][0]["steps"] == 6 and run["laps"][-1]["mean_param_distance"] > 0  # the actor moved
    table = (tmp_path / "out" / "finetune_study.md").read_text()
    assert table.splitlines()[2].startswith("| lru |") and "of 2" in table and "787.8 ± 58.9" in table
    settings = json.loads((tmp_path / "out" / "settings.json").read_text())
    assert settings["params"]["finetune"]["sigma_max"] == 0.1 and settings["params"]["env"]["eval_every_lap"] is False
    with pytest.raises(SystemExit, match="other settings"):
        finetune_study.main([*argv, "--seeds", "0", "--set", "finetune.actor_lr=1e-3"])
    with pytest.raises(SystemExit):
        finetune_study.main([*argv[:2], "--checkpoints", str(tmp_path / "nowhere"), *argv[4:], "--seeds", "0"])
    assert "missing lru_0.eqx" in capsys.readouterr().err
