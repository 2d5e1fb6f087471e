"""Optuna sweeps on real storage: a journal file with two worker processes, a PostgreSQL server that the
test starts itself, a diverging trial that fails while the study goes on, a worker killed mid-trial whose
trial fails and is retried (also the only worker, and up to the retry limit), a resumed grid that queues
each point once, missing checkpoints that stop a sweep before any worker starts, and a study that resumes
only on the clones it started with."""

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.storages.journal import JournalFileBackend

from sweeps.publish import study_folder

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A tiny pretrained LRU for seed 0 (the smoke profile's only seed)."""
    from experiments import demos as demos_cmd
    from experiments import pretrain as pretrain_cmd

    folder = tmp_path_factory.mktemp("sweep")
    demos_cmd.main(["--out", str(folder / "demos"), "--episodes", "2", "--frames", "48"])
    pretrain_cmd.main(["--all-cores", "--demos", str(folder / "demos"), "--cell", "lru", "--hidden", "8",
                       "--latent", "8", "--out", str(folder / "ckpt/lru_0.eqx"), "--epochs", "1", "--seq-len", "16"])
    return folder / "ckpt"


def sweep_env(tmp_path):
    return {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}", "DVC_NO_ANALYTICS": "1"}


def run_bayes(tmp_path, checkpoints, storage, name, trials=3, workers=2, extra=()):
    cmd = [sys.executable, str(ROOT / "sweeps/bayes.py"), "--trials", str(trials), "--profile", "smoke",
           "--workers", str(workers), "--checkpoints", str(checkpoints), "--storage", storage, "--study-name", name,
           "--best-out", str(tmp_path / f"{name}_best.yaml"), "--publish-dir", str(tmp_path / "studies"), *extra]
    result = subprocess.run(cmd, env=sweep_env(tmp_path), capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def assert_complete_study(storage, name, trials):
    study = optuna.load_study(study_name=name, storage=storage)
    states = [t.state for t in study.trials]
    assert len(states) == trials and all(s == optuna.trial.TrialState.COMPLETE for s in states), states
    assert sorted(t.number for t in study.trials) == list(range(trials))
    return study


@pytest.mark.slow
def test_bayes_sweep_with_two_workers_on_one_journal(tmp_path, checkpoints):
    journal = tmp_path / "bayes.journal"
    out = run_bayes(tmp_path, checkpoints, str(journal), "journal-test", extra=["--anchor"])
    assert out.count("COMPLETE") == 3
    study = assert_complete_study(optuna.storages.JournalStorage(JournalFileBackend(str(journal))), "journal-test", 3)
    before = study.user_attrs["before.seed0"]  # the clone's evaluation, once per study
    assert len(before) >= 1 and study.user_attrs["objective"] == "paired"
    from experiments import evaluate as evaluate_cmd  # the clone's own evaluation, as a user would run it

    evaluate_cmd.main(["--checkpoint", str(checkpoints / "lru_0.eqx"), "--tracks", "10001", "--lap-steps", "40",
                       "--out", str(tmp_path / "clone.json")])  # the smoke profile's evaluation
    assert before == [e["return"] for e in json.loads((tmp_path / "clone.json").read_text())["episodes"]]
    for trial in study.trials:  # the value is the median over every evaluation episode of after − before
        after = trial.user_attrs["eval_returns"]["0"]
        assert trial.value == pytest.approx(float(np.median(np.subtract(after, before)))) and len(after) == len(before)
        assert trial.params["anchor"] in (0.0, 0.3, 1.0, 3.0, 10.0)

    from rtrrl.config import load_params

    best = load_params(ROOT / "params.yaml", tmp_path / "journal-test_best.yaml")  # a valid profile
    assert 1e-7 <= best.finetune.actor_lr <= 1e-4
    # the files a sweep commits: summary, profile, journal, clones
    published = study_folder("journal-test", tmp_path / "studies")
    summary = json.loads((published / "summary.json").read_text())
    assert summary["kind"] == "bayes" and summary["states"] == {"COMPLETE": 3} and summary["wall_seconds"] > 0
    assert summary["space"]["actor_lr"] == {"log_uniform": [1e-7, 1e-4]} and len(summary["trials"]) == 3
    assert summary["objective"] == "paired" and summary["before"] == {"seed0": before} and "anchor" in summary["space"]
    assert summary["best"]["value"] == max(t.value for t in study.trials)
    assert (load_params(ROOT / "params.yaml", published / "best.yaml").finetune.actor_lr
            == summary["best"]["params"]["actor_lr"])
    copied = optuna.load_study(study_name="journal-test", storage=optuna.storages.JournalStorage(
        JournalFileBackend(str(published / "study.journal"))))
    assert [t.value for t in copied.trials] == [t.value for t in study.trials]
    from rtrrl.checkpoint import weights_digest  # and the clones it fine-tuned, to resume it on another machine

    assert summary["clones"] == {"lru_0.eqx": weights_digest(checkpoints / "lru_0.eqx")}
    assert (published / "clones/lru_0.eqx").read_bytes() == (checkpoints / "lru_0.eqx").read_bytes()
    from reports.hyperparameters import hyperparameter_lines  # the report's tables read the published files

    page = "\n".join(hyperparameter_lines(best.finetune, tmp_path / "figures", folder=tmp_path / "studies"))
    row = next(line for line in page.splitlines() if line.startswith("| actor learning rate α_A | [1e-7, 1e-4]"))
    assert row.endswith(f"| {summary['best']['params']['actor_lr']:.3g} |") and "No grid study published yet" in page
    assert ("sweeps/journal-test_importance.png" in page) == (tmp_path / "figures/journal-test_importance.png").exists()

    from experiments.studies import (
        replicate,  # the best trial again: with its own noise it gives its value, with other noise another
    )

    top = max(study.trials, key=lambda t: t.value)
    replicate.main(["--study-name", "journal-test", "--storage", str(journal), "--top", "1", "--draws", "1",
                    "--offsets", "0", "--jobs", "1", "--out", str(published)])
    (row,) = json.loads((published / "replicates.json").read_text())
    assert row["trial"] == top.number and [d["noise_seed_offset"] for d in row["replicates"]] == [100, 0]
    assert row["replicates"][1]["paired"] == pytest.approx(top.value, rel=1e-6, abs=0)
    run = json.loads((published / f"replicates/trial_{top.number}/noise_+100/runs/lru_0.json").read_text())
    assert [e["return"] for e in run["before"]] == before and run["laps"] != []
    assert f"| {top.number} | " in (published / "replicates.md").read_text()
    page = "\n".join(hyperparameter_lines(best.finetune, tmp_path / "figures", folder=tmp_path / "studies"))
    # the report shows them
    assert "experiments/studies/replicate.py --study-name journal-test" in page and f"| {top.number} | " in page

    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = client.search_runs([client.get_experiment_by_name("rtrrl").experiment_id])
    trials = [r for r in runs if r.data.tags.get("rtrrl.stage") == "sweep:journal-test" and "trial" in r.data.tags]
    assert sorted(int(r.data.tags["trial"]) for r in trials) == [0, 1, 2]
    assert all("objective" in r.data.metrics for r in trials)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres():
    """A real PostgreSQL server on 127.0.0.1, run as the `postgres` user in a temporary data folder."""
    bindir = next(iter(sorted(Path("/usr/lib/postgresql").glob("*/bin"))), None)
    if bindir is None or shutil.which("runuser") is None:
        pytest.skip("PostgreSQL server binaries not installed (.ci/run installs Debian's postgresql)")
    home = Path(tempfile.mkdtemp(prefix="rtrrl-pg-"))  # pytest's tmp_path is not traversable by postgres
    home.chmod(0o755)
    data, port = home / "data", free_port()
    data.mkdir()
    shutil.chown(data, "postgres")
    as_postgres = ["runuser", "-u", "postgres", "--"]
    subprocess.run(as_postgres + [str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres"],
                   check=True, capture_output=True)
    subprocess.run(as_postgres + [str(bindir / "pg_ctl"), "-D", str(data), "-w", "-l", str(data / "log"), "-o",
                                  f"-p {port} -k {data} -c listen_addresses=127.0.0.1", "start"],
                   check=True, capture_output=True)
    try:
        subprocess.run(as_postgres + [str(bindir / "createdb"), "-h", "127.0.0.1", "-p", str(port), "optuna"],
                       check=True, capture_output=True)
        yield f"postgresql+psycopg2://postgres@127.0.0.1:{port}/optuna"
    finally:
        subprocess.run(as_postgres + [str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "stop"],
                       capture_output=True)
        shutil.rmtree(home, ignore_errors=True)


@pytest.mark.slow
def test_bayes_sweep_with_two_workers_on_postgresql(tmp_path, checkpoints, postgres):
    run_bayes(tmp_path, checkpoints, postgres, "postgres-test")
    assert_complete_study(postgres, "postgres-test", 3)


@pytest.mark.slow
def test_a_diverging_trial_fails_and_the_study_goes_on(tmp_path, checkpoints):
    journal = tmp_path / "diverge.journal"
    storage = optuna.storages.JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(study_name="diverge", storage=storage, direction="maximize")
    # out of the search space on purpose (Optuna warns and uses it): the updates overflow
    study.enqueue_trial({"actor_lr": 1e30, "critic_lr": 1e30, "penalty": 0.0, "warmup_steps": 0, "decay": "constant"})
    out = run_bayes(tmp_path, checkpoints, str(journal), "diverge", trials=2, workers=1)  # resumes the study
    trials = optuna.load_study(study_name="diverge", storage=storage).trials
    assert [t.state for t in trials] == [optuna.trial.TrialState.FAIL, optuna.trial.TrialState.COMPLETE], out
    assert trials[0].params["actor_lr"] == 1e30 and trials[1].value is not None


def test_a_resumed_study_keeps_its_objective(tmp_path):
    """A study that has run trials without a recorded objective used the median; resuming it as paired stops."""
    from sweeps import driver

    args = argparse.Namespace(cell="lru", profile=None, seeds_per_trial=1, objective="paired", checkpoints=tmp_path,
                              overrides=[], draws=1)
    study = optuna.create_study(direction="maximize")
    driver.describe(study, "bayes", args, {})  # a fresh study takes the objective it is given
    assert study.user_attrs["objective"] == "paired"
    old = optuna.create_study(direction="maximize")
    old.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=1)
    with pytest.raises(SystemExit, match="--objective median"):
        driver.describe(old, "bayes", args, {})
    driver.describe(old, "bayes", argparse.Namespace(**{**vars(args), "objective": "median"}), {})
    # and its noise draws: a study with finished trials and none recorded drew once per seed
    with pytest.raises(SystemExit, match="--draws 1"):
        driver.describe(old, "bayes", argparse.Namespace(**{**vars(args), "objective": "median", "draws": 2}), {})


@pytest.mark.slow
def test_a_trial_with_two_noise_draws_is_judged_on_both(tmp_path, checkpoints):
    """--draws 2: each seed is fine-tuned with noise seeds s and s + 100, its laps report at their own pruning
    steps, and the value is the paired change over both draws' episodes."""
    journal = tmp_path / "draws.journal"
    run_bayes(tmp_path, checkpoints, str(journal), "draws", trials=1, workers=1, extra=["--draws", "2"])
    study = assert_complete_study(optuna.storages.JournalStorage(JournalFileBackend(str(journal))), "draws", 1)
    trial, before = study.trials[0], study.user_attrs["before.seed0"]
    after = trial.user_attrs["eval_returns"]
    assert sorted(after) == ["0", "0.draw1"] and study.user_attrs["draws"] == 2
    assert trial.value == pytest.approx(float(np.median(np.subtract(after["0"] + after["0.draw1"], before + before))))
    steps = sorted(trial.intermediate_values)
    first, second = [s for s in steps if s < 100], [s for s in steps if s >= 100]
    assert first and [s - 100 for s in second] == first  # the same laps of draw 1, 100 steps on
    assert [trial.intermediate_values[s] for s in first] != [trial.intermediate_values[s] for s in second]
    with pytest.raises(AssertionError, match="--draws 2"):  # resuming with another count stops
        run_bayes(tmp_path, checkpoints, str(journal), "draws", trials=2, workers=1)


def test_missing_checkpoints_stop_the_sweep_before_any_worker_starts(tmp_path):
    from sweeps import driver

    journal, folder = tmp_path / "never.journal", tmp_path / "none"
    cmd = [sys.executable, str(ROOT / "sweeps/bayes.py"), "--trials", "3", "--profile", "smoke", "--workers", "2",
           "--checkpoints", str(folder), "--storage", str(journal)]
    result = subprocess.run(cmd, env=sweep_env(tmp_path), capture_output=True, text=True, timeout=300)
    assert result.returncode == 1 and not journal.exists()
    (error,) = result.stderr.splitlines()  # the smoke profile pretrains other models than params.yaml's
    assert re.fullmatch(re.escape(
        f"error: checkpoint(s) missing: {folder}/lru_0.eqx; make them with: python experiments/profile.py smoke "
        f"&& dvc repro pretrain@lru-0 (it writes {ROOT}/checkpoints/pretrain/), ") + r"≈ \d+ (s|min) on one core",
        error)
    assert driver.make_checkpoints_command("lru", [0, 3], None, True) == "dvc repro pretrain@lru-0 pretrain@lru-3"
    # the first line says what the sweep runs on; so does the study's default name
    assert result.stdout.splitlines()[0] == (
        f"study bayes-lru-paper+smoke-40steps: profile paper+smoke ({ROOT}/params.yaml, --profile smoke), 40 steps "
        "per lap, 2 laps per trial and seed, cell lru, seeds [0]")


def test_a_fresh_clone_sweep_says_what_to_run_and_how_long_it_takes(tmp_path):
    """`python sweeps/bayes.py --trials 100` on the paper profile: one line with the pretrain stages and their time."""
    from experiments.estimate import duration, seconds
    from rtrrl.config import Params

    cmd = [sys.executable, str(ROOT / "sweeps/bayes.py"), "--trials", "100", "--checkpoints", str(tmp_path / "none"),
           "--storage", str(tmp_path / "never.journal")]
    result = subprocess.run(cmd, env=sweep_env(tmp_path), capture_output=True, text=True, timeout=300)
    stages = ["check_params", "demos"] + [f"pretrain@lru-{s}" for s in range(5)]
    assert result.returncode == 1 and result.stderr.splitlines()[0].endswith(
        "; make them with: dvc repro pretrain@lru-0 pretrain@lru-1 pretrain@lru-2 pretrain@lru-3 pretrain@lru-4 "
        f"(it writes {ROOT}/checkpoints/pretrain/), {duration(seconds(Params(), stages))} on one core")
    assert result.stdout.startswith("study bayes-lru-paper-1000steps: profile paper ")


KILLED = 1  # the trial whose worker kills itself, mid-trial, on its first attempt


def toy_worker(args, index, n_trials):
    """A sweep worker with a trial of milliseconds; the process running trial KILLED dies by SIGKILL."""
    from sweeps import driver

    def objective(trial):
        x = trial.suggest_float("x", 0.0, 1.0)
        trial.report(x, step=0)
        if trial.number == KILLED:
            os.kill(os.getpid(), signal.SIGKILL)
        return x

    study = optuna.load_study(study_name=args.study_name, storage=driver.storage(args.storage, args.study_name))
    driver.optimize(study, objective, n_trials)


def run_toy_sweep(tmp_path, monkeypatch, storage_url: str, trials: int = 4, workers: int = 2):
    from sweeps import driver

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    args = argparse.Namespace(workers=workers, study_name="toy", storage=storage_url)
    optuna.create_study(study_name="toy", storage=driver.storage(storage_url, "toy"), direction="maximize")

    def open_study(args):
        return optuna.load_study(study_name=args.study_name, storage=driver.storage(args.storage, args.study_name))

    driver.run_workers(toy_worker, args, open_study, lambda study: max(trials - driver.finished_trials(study), 0))
    study = open_study(args)
    assert driver.finished_trials(study) == trials
    return study


def assert_killed_trial_failed_and_retried(study, trials):
    by_number = {t.number: t for t in study.get_trials()}
    assert by_number[KILLED].state == optuna.trial.TrialState.FAIL
    (retry,) = [t for t in by_number.values() if t.system_attrs.get("failed_trial") == KILLED]
    assert retry.state == optuna.trial.TrialState.COMPLETE and retry.params == by_number[KILLED].params
    states = sorted(t.state.name for t in by_number.values())
    assert states == ["COMPLETE"] * trials + ["FAIL"], states


def test_a_killed_worker_fails_its_trial_and_the_study_reaches_its_trial_count(tmp_path, monkeypatch, capfd):
    study = run_toy_sweep(tmp_path, monkeypatch, str(tmp_path / "toy.journal"))
    assert_killed_trial_failed_and_retried(study, 4)
    out = capfd.readouterr().out
    assert f"trial {KILLED}: FAIL, its worker" in out and "1 worker(s) killed" in out, out


def test_a_killed_only_worker_leaves_the_driver_alive_and_the_study_reaches_its_trial_count(tmp_path, monkeypatch,
                                                                                            capfd):
    study = run_toy_sweep(tmp_path, monkeypatch, str(tmp_path / "toy.journal"), workers=1)  # also one share
    assert_killed_trial_failed_and_retried(study, 4)
    assert "1 worker(s) killed (exit codes [-9])" in capfd.readouterr().out


def test_a_killed_worker_on_postgresql(tmp_path, monkeypatch, postgres):
    assert_killed_trial_failed_and_retried(run_toy_sweep(tmp_path, monkeypatch, postgres), 4)


def test_rerunning_a_killed_sweep_recovers_its_trials(tmp_path, capsys):
    from sweeps import driver

    storage = driver.storage(str(tmp_path / "dead.journal"), "dead")
    study = optuna.create_study(study_name="dead", storage=storage)
    dead = subprocess.Popen(["true"])
    dead.wait()  # a pid that is gone
    records = {  # trial number → its worker
        0: {"pid": dead.pid},
        1: {},  # this process: alive
        2: {"host": "another-machine", "pid": dead.pid},
        3: {"pid_ns": "pid:[4026531999]", "pid": dead.pid},  # another container on this host
        4: {"trial": 0, "pid": dead.pid},  # not its own record: not yet recorded
    }
    for number, record in records.items():
        study.ask().set_user_attr(driver.WORKER, {**driver.worker_record(number), **record})
    driver.fail_dead_workers(optuna.load_study(study_name="dead", storage=storage))
    states = [t.state.name for t in optuna.load_study(study_name="dead", storage=storage).trials]
    assert states == ["FAIL"] + ["RUNNING"] * 4 + ["WAITING"], states
    assert "trial 0: FAIL, its worker" in capsys.readouterr().out


def kill_running_trial(study, dead_pid: int) -> int:
    """Start the study's next trial (a waiting one first) in a worker that is gone; its number."""
    from sweeps import driver

    trial = study.ask()
    trial.set_user_attr(driver.WORKER, {**driver.worker_record(trial.number), "pid": dead_pid})
    return trial.number


def test_three_deaths_in_one_retry_chain_stop_at_the_retry_limit(tmp_path, capsys):
    from sweeps import driver

    storage = driver.storage(str(tmp_path / "chain.journal"), "chain")
    study = optuna.create_study(study_name="chain", storage=storage)
    dead = subprocess.Popen(["true"])
    dead.wait()
    assert kill_running_trial(study, dead.pid) == 0
    driver.fail_dead_workers(study)
    retry = study.ask()  # trial 1 runs with the user attributes of trial 0, its dead worker's record too
    assert retry.number == 1 and retry.user_attrs[driver.WORKER]["trial"] == 0
    driver.fail_dead_workers(study)  # not yet recorded by its worker: not failed
    assert study.get_trials(deepcopy=False)[1].state == optuna.trial.TrialState.RUNNING
    retry.set_user_attr(driver.WORKER, {**driver.worker_record(1), "pid": dead.pid})
    driver.fail_dead_workers(study)
    assert kill_running_trial(study, dead.pid) == 2
    driver.fail_dead_workers(study)
    lines = [line.split(": ", 1)[1] for line in capsys.readouterr().out.splitlines()]
    assert [line.split("; ")[1] for line in lines] == ["queued again (retry 1 of 2)", "queued again (retry 2 of 2)",
                                                       "2 retries: not again"], lines
    fresh = optuna.load_study(study_name="chain", storage=driver.storage(str(tmp_path / "chain.journal"), "chain"))
    for s in (study, fresh):  # the cached trials keep their own retry history
        assert [t.state.name for t in s.get_trials()] == ["FAIL"] * 3
        assert [driver.RETRY.retry_history(t) for t in s.get_trials()] == [[], [0], [0, 1]]
        assert driver.finished_trials(s) == 1  # trials 0 and 1 were replaced by retries


def test_a_resumed_grid_study_queues_each_point_once(tmp_path):
    from sweeps import driver, grid

    storage = driver.storage(str(tmp_path / "grid.journal"), "grid")
    wanted = [{"actor_lr": lr, "warmup_steps": 0} for lr in grid.GRID["actor_lr"]]
    study = optuna.create_study(study_name="grid", storage=storage)
    assert grid.enqueue_todo(study, wanted) == 0
    trial = study.ask()  # the first point runs and completes
    trial.suggest_categorical("actor_lr", grid.GRID["actor_lr"])
    trial.suggest_categorical("warmup_steps", grid.GRID["warmup_steps"])
    study.tell(trial, 1.0)
    for _ in range(2):  # the sweep killed and resumed twice
        resumed = optuna.load_study(study_name="grid", storage=driver.storage(str(tmp_path / "grid.journal"), "grid"))
        assert grid.enqueue_todo(resumed, wanted) == 1
        queued = [t.system_attrs["fixed_params"] for t in resumed.get_trials(states=(optuna.trial.TrialState.WAITING,))]
        assert queued == wanted[1:]


@pytest.mark.slow
def test_a_sweep_worker_killed_mid_trial(tmp_path, checkpoints):
    """bayes.py with two workers on a journal; the test kills the worker of the first running trial."""
    journal = tmp_path / "killed.journal"
    cmd = [sys.executable, str(ROOT / "sweeps/bayes.py"), "--trials", "3", "--profile", "smoke", "--workers", "2",
           "--checkpoints", str(checkpoints), "--storage", str(journal), "--study-name", "killed",
           "--best-out", str(tmp_path / "best.yaml"), "--publish-dir", str(tmp_path / "studies")]
    sweep = subprocess.Popen(cmd, env=sweep_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    killed = None
    while killed is None and sweep.poll() is None:
        time.sleep(0.2)
        if journal.exists():
            try:
                study = optuna.load_study(study_name="killed", storage=optuna.storages.JournalStorage(
                    JournalFileBackend(str(journal))))
            except KeyError:  # the journal file exists before the study's record is in it
                continue
            running = [t for t in study.get_trials(states=(optuna.trial.TrialState.RUNNING,))
                       if "worker" in t.user_attrs]
            if running:
                killed = running[0].number
                os.kill(running[0].user_attrs["worker"]["pid"], signal.SIGKILL)
    out, _ = sweep.communicate(timeout=900)
    assert sweep.returncode == 0 and killed is not None, out[-3000:]
    study = optuna.load_study(study_name="killed", storage=optuna.storages.JournalStorage(
        JournalFileBackend(str(journal))))
    states = {t.number: t.state.name for t in study.trials}
    assert states[killed] == "FAIL" and sorted(states.values()) == ["COMPLETE"] * 3 + ["FAIL"], (states, out[-3000:])


def test_pruning_sees_only_the_laps_in_which_the_actor_learns():
    """Laps held by `finetune.delay_steps` are the clone's in every trial: they go to MLflow, not to the pruner."""
    import dataclasses

    from rtrrl.config import load_params
    from rtrrl.stages import first_learning_lap
    from sweeps.objective import report_lap

    params = load_params(ROOT / "params.yaml")
    held = dataclasses.replace(params, finetune=dataclasses.replace(params.finetune, delay_steps=2500))
    assert first_learning_lap(held) == 3 and first_learning_lap(params) == -(-params.finetune.delay_steps // 1000)

    class Run:  # the MLflow side is tested in test_tracking.py
        def log_metrics(self, *a, **k): ...
        def flush(self): ...

    trial = optuna.create_study().ask()
    for seed in (0, 2):
        for lap, ret in enumerate([10.0, 20.0, 30.0, 40.0, 60.0]):
            report_lap(trial, Run(), seed, {"lap": lap, "return": ret + seed, "mean_skipped": 0, "mean_restored": 0},
                       first_lap=3)
    assert trial.storage.get_trial(trial._trial_id).intermediate_values == {3: 40.0, 4: 60.0, 2003: 42.0, 2004: 62.0}


def test_the_bayes_pruner_stops_a_trial_that_is_worse_lap_by_lap_not_one_that_differs_by_noise():
    """Paired laps (the same seed and lap) against the best trial: a trial 30 below it on every lap is pruned,
    one that is ±5 around it is not."""
    from sweeps import bayes

    study = optuna.create_study(direction="maximize", pruner=bayes.PRUNER)
    laps = [680.0, 660.0, 700.0, 690.0, 640.0, 710.0, 675.0]
    best = study.ask()
    for lap, ret in enumerate(laps):
        best.report(ret, step=lap)
    study.tell(best, 620.0)

    def pruned_after(offsets) -> int | None:
        trial = study.ask()
        for lap, (ret, offset) in enumerate(zip(laps, offsets)):
            trial.report(ret + offset, step=lap)
            if trial.should_prune():
                study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                return lap
        study.tell(trial, 600.0)
        return None

    assert pruned_after([5.0, -5.0, 4.0, -3.0, 5.0, -4.0, 2.0]) is None
    assert pruned_after([-30.0] * 7) in (3, 4, 5, 6)


def test_grid_points_around_a_baseline_off_the_papers_grid_can_be_suggested(tmp_path):
    """A profile's actor lr 3e-6 is no value of the paper's grid: its OFAT points must still run as trials."""
    from sweeps import grid

    baseline = {"actor_lr": 3e-6, "critic_lr": 1e-4, "entropy": 0.0, "penalty": 1e-5, "warmup_steps": 0}
    values = grid.grid_with(baseline)
    assert values["actor_lr"] == [1e-3, 1e-4, 1e-5, 3e-6, 1e-6] and values["critic_lr"] == grid.GRID["critic_lr"]
    wanted = grid.points(values, baseline, full=False)
    assert len(wanted) == 1 + sum(len(v) - 1 for v in values.values()) and wanted[0] == baseline
    study = optuna.create_study()
    grid.enqueue_todo(study, wanted)
    asked = [study.ask() for _ in wanted]
    assert all(grid.is_grid_point(t) for t in asked) and not grid.is_grid_point(study.ask())  # the queue is dry
    assert [grid.suggest(t, values) for t in asked] == wanted


def sleepy_worker(args, index, n_trials):
    """A worker that would run for 10 minutes: it only writes its pid."""
    from rtrrl.runtime import exit_with_parent

    exit_with_parent(poll_s=0.1)
    Path(args.pidfile).write_text(str(os.getpid()))
    time.sleep(600)


def test_a_killed_sweep_takes_its_workers_with_it(tmp_path):
    """SIGKILL the sweep process: its spawned worker must not live on (and write into the study)."""
    pidfile = tmp_path / "worker.pid"
    code = ("import argparse; from sweeps import driver; from tests import test_sweeps; "
            f"driver.run_round(test_sweeps.sleepy_worker, argparse.Namespace(workers=1, pidfile={str(pidfile)!r}), 1)")
    sweep = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    deadline = time.time() + 120
    while not pidfile.exists() and time.time() < deadline:
        time.sleep(0.1)
    worker = int(pidfile.read_text())
    sweep.kill()
    sweep.wait()
    deadline = time.time() + 10
    while time.time() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(worker, signal.SIGKILL)
    pytest.fail("the worker outlived its sweep")


def test_a_studys_busy_time_leaves_out_the_time_between_its_sessions():
    from datetime import datetime, timedelta

    from sweeps.publish import busy_seconds

    t0 = datetime(2026, 12, 21, 22, 0)
    at = lambda minutes: t0 + timedelta(minutes=minutes)
    # two workers overlapping in one session (0–10, 5–12), one span inside another (6–8), then a later session
    spans = [(at(5), at(12)), (at(0), at(10)), (at(6), at(8)), (at(600), at(603))]
    assert busy_seconds(spans) == (12 + 3) * 60
    assert busy_seconds([]) == 0.0


def test_a_study_resumes_only_on_the_clones_it_started_with(tmp_path, checkpoints):
    """The study records its clones' weights; a copy with other metadata is the same clone, one changed weight
    makes another clone and stops the resume."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from rtrrl.checkpoint import load_model, save_model
    from sweeps import driver

    args = argparse.Namespace(checkpoints=checkpoints, cell="lru", seeds_per_trial=None)
    params = driver.load(argparse.Namespace(params=ROOT / "params.yaml", profile="smoke", overrides=[]))
    study = optuna.create_study(direction="maximize")
    driver.check_clones(study, driver.clone_digests(args, params))
    assert list(study.user_attrs["clones"]) == ["lru_0.eqx"]

    spec, model, _ = load_model(checkpoints / "lru_0.eqx")
    save_model(tmp_path / "same/lru_0.eqx", spec, model, {"stage": "rebuilt elsewhere"})
    driver.check_clones(study, driver.clone_digests(
        argparse.Namespace(**{**vars(args), "checkpoints": tmp_path / "same"}), params))
    leaves, treedef = jax.tree_util.tree_flatten(model)
    first = next(i for i, leaf in enumerate(leaves) if eqx.is_inexact_array(leaf))
    leaves[first] = leaves[first] + jnp.float32(1e-6)
    save_model(tmp_path / "other/lru_0.eqx", spec, treedef.unflatten(leaves))
    other = argparse.Namespace(**{**vars(args), "checkpoints": tmp_path / "other"})
    with pytest.raises(SystemExit, match="fine-tunes other clones: lru_0.eqx weights"):
        driver.check_clones(study, driver.clone_digests(other, params))


def sleepy_trial_worker(args, index, n_trials):
    """A sweep worker whose trials (an MLflow run each, as sweeps/objective.py's) run until a signal stops them."""
    from rtrrl import tracking
    from sweeps import driver
    from sweeps.stop import check_stop

    def objective(trial):
        trial.suggest_float("x", 0.0, 1.0)
        with tracking.child_run(f"sweep:{args.study_name}", driver.group_of(args.study_name), f"trial-{trial.number}",
                                tags={"trial": trial.number}):
            for _ in range(6000):  # laps of 0.1 s, as sweeps/objective.py's, each ending with `check_stop`
                time.sleep(0.1)
                check_stop()

    study = optuna.load_study(study_name=args.study_name, storage=driver.storage(args.storage, args.study_name))
    driver.optimize(study, objective, n_trials)


@pytest.mark.slow
@pytest.mark.parametrize("sent_to", ["the sweep", "its process group"])  # kill -INT PID; Ctrl-C in a terminal
def test_sigint_stops_the_sweep_and_its_workers_and_fails_their_trials_and_runs(tmp_path, sent_to):
    journal = tmp_path / "stopped.journal"
    code = ("import argparse, optuna; from sweeps import driver; from tests import test_sweeps; "
            f"args = argparse.Namespace(workers=2, study_name='stopped', storage={str(journal)!r}); "
            "optuna.create_study(study_name='stopped', storage=driver.storage(args.storage, 'stopped')); "
            "driver.run_workers(test_sweeps.sleepy_trial_worker, args, lambda a: optuna.load_study("
            "study_name='stopped', storage=driver.storage(a.storage, 'stopped')), "
            "lambda study: max(4 - driver.finished_trials(study), 0))")
    env = {**sweep_env(tmp_path), "DVC_ROOT": str(tmp_path), "PYTHONPATH": str(ROOT)}
    sweep = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, start_new_session=True)
    storage = lambda: optuna.storages.JournalStorage(JournalFileBackend(str(journal)))  # noqa: E731
    deadline, running, runs, client = time.time() + 240, [], [], None
    import mlflow

    while len(running) < 2 or len(runs) < 2:  # both workers in a trial, each with its MLflow run
        assert sweep.poll() is None and time.time() < deadline, sweep.stdout.read()[-3000:]
        time.sleep(0.2)
        if journal.exists():  # the sweep made the MLflow store before its workers started (no schema race)
            trials = optuna.load_study(study_name="stopped", storage=storage()).get_trials(
                states=(optuna.trial.TrialState.RUNNING,))
            running = [t for t in trials if "worker" in t.user_attrs]
        if len(running) == 2:
            client = client or mlflow.MlflowClient(env["MLFLOW_TRACKING_URI"])  # made once the sweep made the store
            runs = client.search_runs([client.get_experiment_by_name("rtrrl").experiment_id],
                                      "attributes.status = 'RUNNING' and tags.trial != ''")
    if sent_to == "the sweep":
        os.kill(sweep.pid, signal.SIGINT)
    else:
        os.killpg(sweep.pid, signal.SIGINT)
    try:
        out, _ = sweep.communicate(timeout=120)
    finally:  # nothing of it outlives the test, whatever happened
        with contextlib.suppress(ProcessLookupError):
            os.killpg(sweep.pid, signal.SIGKILL)
    assert sweep.returncode == 130 and "Traceback" not in out and "failed with" not in out, out[-3000:]
    assert "[stopped] interrupted: trial(s) 0, 1 failed and queued again; 0 trials finished." in out, out[-3000:]
    for trial in running:  # the workers are gone
        with pytest.raises(ProcessLookupError):
            os.kill(trial.user_attrs["worker"]["pid"], 0)
    states = [t.state.name for t in optuna.load_study(study_name="stopped", storage=storage()).trials]
    assert states == ["FAIL", "FAIL", "WAITING", "WAITING"], states  # queued again: the next run goes on with them
    runs = client.search_runs([client.get_experiment_by_name("rtrrl").experiment_id])
    trial_runs = sorted((r.info.run_name, r.info.status) for r in runs if "trial" in r.data.tags)
    assert trial_runs == [("sweep:stopped/trial-0", "FAILED"), ("sweep:stopped/trial-1", "FAILED")], trial_runs
    (parent,) = [r for r in runs if r.data.tags.get("rtrrl.parent") == "true"]
    assert parent.info.status == "FAILED" and parent.info.end_time is not None
