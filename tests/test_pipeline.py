"""The smoke pipeline end to end in a fresh clone, its (cell, seed) members side by side
(`experiments/repro.py --jobs 2`: DVC's queue, then `dvc repro` from the run cache); then the report and the
MLflow runs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from tests.browser import images_loaded, screenshot

ROOT = Path(__file__).resolve().parents[1]


def run(cmd, cwd, env):
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert result.returncode == 0, f"{cmd} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


def profiled_clone(tmp_path: Path, *profiles: str) -> tuple[Path, dict]:
    """A fresh clone of the repository with params.yaml of `profiles`, and the environment to run it in."""
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PYTHONPATH": str(clone)}
    env.pop("MLFLOW_TRACKING_URI", None)
    run([sys.executable, "experiments/profile.py", *profiles], clone, env)
    return clone, env


@pytest.mark.slow
def test_smoke_pipeline_with_dvc_repro_in_a_clone(tmp_path):
    clone, env = profiled_clone(tmp_path, "smoke")
    timings = run([sys.executable, "experiments/repro.py", "--jobs", "2", "--poll", "1"], clone, env).stdout
    assert "| pretrain | 3 |" in timings and "| linetracking_pretrain | 1 |" in timings and "wall " in timings
    times = run([sys.executable, "experiments/repro.py", "--times"], clone, env).stdout  # the same, from MLflow
    assert "| pretrain | 3 |" in times and "wall " not in times
    assert "Data and pipelines are up to date." in run(["dvc", "repro"], clone, env).stdout  # nothing left to do
    # the members' experiments are gone
    assert run(["dvc", "exp", "list", "--name-only"], clone, env).stdout.strip() == ""

    report = (clone / "reports/report.md").read_text()
    for figure in ["pretrain_val_loss", "eval_boxplot", "finetune_laps", "finetune_eval_laps", "finetune_diagnostics",
                   "finetune_trajectories", "eval_trajectories", "shift_laps", "ppo_laps",
                   "autoencoder", "actions"]:
        assert (clone / f"reports/carracing/{figure}.png").stat().st_size > 1000, figure
        assert f"carracing/{figure}.png" in report
    assert "| lru |" in report
    centreline = [line for line in report.splitlines() if line.startswith(("| lru | pretrained |", "| lru | RTRRL |",
                                                                           "| lru | PPO |"))]
    assert len(centreline) == 3 and all(line.count("|") == 8 for line in centreline)  # where the penalty comes from
    assert "nan" not in report.lower()  # no NaN cell: a part of the track no lap reached says so
    ppo_rows = [line for line in report.splitlines() if line.startswith("| lru |") and "±" in line]
    assert len(ppo_rows) == 1 and "nan" not in ppo_rows[0]  # the PPO-vs-RTRRL table has both numbers
    summary = [line for line in report.splitlines() if line.startswith(("| RTRRL, ", "| PPO, "))]
    assert len(summary) == 6 and "| RTRRL, lrcssm | 775.4 ± 58.9 |" in report and "—" not in "".join(summary)
    for figure in ["pretrain_val_loss", "eval_boxplot", "finetune_laps", "finetune_intervention",
                   "finetune_diagnostics", "finetune_trajectories", "eval_trajectories", "shift_laps", "shift_sun_laps",
                   "autoencoder", "actions"]:
        assert (clone / f"reports/linetracking/{figure}.png").stat().st_size > 1000, figure
        assert f"linetracking/{figure}.png" in report
    assert "**lrcssm**" in report and "| log.mcap | 0 |" in report  # a lap table read from the MCAP log
    page = clone / "reports/report.html"  # the same page in a browser: every figure loads, the page draws
    loaded, total = images_loaded(page)
    assert len(loaded) == total == report.count("![")
    shot = plt.imread(screenshot(page, tmp_path / "report.png"))
    assert shot.shape[1] == 1280 and shot[..., :3].std() > 0.05  # not a blank page
    sessions = sorted((clone / "data/linetracking/demos").glob("session_*"))
    assert len(sessions) == 2 and len(list(sessions[0].glob("frame_*.npz"))) == 200

    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{clone / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("rtrrl")
    runs = client.search_runs([experiment.experiment_id], max_results=500)
    parents = {r.info.run_id: r.data.tags["rtrrl.stage"] for r in runs if r.data.tags.get("rtrrl.parent") == "true"}
    assert len(parents) == len(set(parents.values())), sorted(parents.values())  # members side by side, one parent
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    for stage in ["pretrain", "evaluate_pretrained", "finetune", "evaluate_finetuned", "shift", "ppo", "evaluate_ppo"]:
        mine = [r for r in children if parents.get(r.data.tags["mlflow.parentRunId"]) == stage]
        assert sorted((r.data.tags["cell"], r.data.tags["seed"]) for r in mine) == [
            ("ctrnn", "0"), ("lrcssm", "0"), ("lru", "0")], stage
        assert all(r.info.status == "FINISHED" for r in mine)
    pretrain = [r for r in children if parents[r.data.tags["mlflow.parentRunId"]] == "pretrain"][0]
    history = client.get_metric_history(pretrain.info.run_id, "val_loss")
    assert [m.step for m in history] == [0, 1]  # one value per epoch
    for stage in ["linetracking_pretrain", "linetracking_evaluate_pretrained", "linetracking_finetune",
                  "linetracking_evaluate_finetuned", "linetracking_shift", "linetracking_shift_sun"]:
        mine = [r for r in children if parents.get(r.data.tags["mlflow.parentRunId"]) == stage]
        assert ([(r.data.tags["cell"], r.data.tags["seed"], r.info.status) for r in mine]
                == [("lrcssm", "0", "FINISHED")]), stage
    lt = [r for r in children if parents[r.data.tags["mlflow.parentRunId"]] == "linetracking_finetune"][0]
    assert [m.step for m in client.get_metric_history(lt.info.run_id, "intervention")] == [0, 1]  # per lap
    artifacts = {a.path for a in client.list_artifacts(lt.info.run_id, "mcap")}
    assert artifacts == {"mcap/log.mcap"}
    finetune = [r for r in children if parents[r.data.tags["mlflow.parentRunId"]] == "finetune"][0]
    laps = sorted(client.get_metric_history(finetune.info.run_id, "return"), key=lambda m: m.step)
    assert [m.step for m in laps] == [0, 1]  # per lap, stamped when the lap ended (not when the stage logged it)
    tags = finetune.data.tags
    summary = json.loads((clone / f"metrics/finetune/{tags['cell']}_{tags['seed']}.json").read_text())
    ended = [lap["time"] for lap in summary["laps"]]
    assert [m.timestamp for m in laps] == [int(t * 1000) for t in ended] and ended[0] < ended[1]
    assert finetune.data.params["finetune.laps"] == "2"

    from tests.test_export_results import check_the_report_is_made_again_from_its_export

    check_the_report_is_made_again_from_its_export(clone, env, tmp_path)  # the results committed, the same report


@pytest.mark.slow
def test_the_recommended_profile_builds_paper_like_clones_and_fine_tunes_them_with_its_recipe(tmp_path):
    """`profile.py smoke recommended` (the smoke sizes, then the recipe) and `dvc repro` of one member: the clone is
    the epoch of lowest validation loss of 8, and the fine-tuning stage runs the recipe (its params in MLflow)."""
    import yaml

    from rtrrl.checkpoint import load_model

    clone, env = profiled_clone(tmp_path, "smoke", "recommended")
    run(["dvc", "repro", "finetune@lrcssm-0"], clone, env)  # with the stages it needs: demos, pretrain
    *_, meta = load_model(clone / "checkpoints/pretrain/lrcssm_0.eqx")
    history = meta["history"]
    scored = [row for row in history if "score" in row]
    (kept,) = [row for row in history if row.get("best")]
    assert len(history) == 8 and len(scored) >= 2 and kept["val_loss"] == min(row["val_loss"] for row in scored)

    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{clone / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("rtrrl").experiment_id])
    (finetune,) = [r for r in runs
                   if r.data.tags.get("rtrrl.stage") == "finetune" and "mlflow.parentRunId" in r.data.tags]
    recipe = yaml.safe_load((ROOT / "experiments/profiles/recommended.yaml").read_text())
    for section in ("finetune", "env"):
        for key, value in recipe[section].items():
            assert finetune.data.params[f"{section}.{key}"] == str(value), key
