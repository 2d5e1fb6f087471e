"""Optuna sweeps on real storage: a journal file with two worker processes, a PostgreSQL server that the
test starts itself, and a diverging trial that fails while the study goes on."""

import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import optuna
import pytest
from optuna.storages.journal import JournalFileBackend

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
sys.path.insert(0, str(ROOT / "sweeps"))


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A tiny pretrained LRU for seed 0 (the smoke profile's only seed)."""
    import demos as demos_cmd
    import pretrain as pretrain_cmd

    folder = tmp_path_factory.mktemp("sweep")
    demos_cmd.main(["--out", str(folder / "demos"), "--episodes", "2", "--frames", "48"])
    pretrain_cmd.main(["--demos", str(folder / "demos"), "--cell", "lru", "--hidden", "8", "--latent", "8",
                       "--out", str(folder / "ckpt/lru_0.eqx"), "--epochs", "1", "--seq-len", "16"])
    return folder / "ckpt"


def sweep_env(tmp_path):
    return {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}", "DVC_NO_ANALYTICS": "1"}


def run_bayes(tmp_path, checkpoints, storage, name, trials=3, workers=2):
    cmd = [sys.executable, str(ROOT / "sweeps/bayes.py"), "--trials", str(trials), "--profile", "smoke",
           "--workers", str(workers), "--checkpoints", str(checkpoints), "--storage", storage, "--study-name", name,
           "--best-out", str(tmp_path / f"{name}_best.yaml")]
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
    out = run_bayes(tmp_path, checkpoints, str(journal), "journal-test")
    assert out.count("COMPLETE") == 3
    assert_complete_study(optuna.storages.JournalStorage(JournalFileBackend(str(journal))), "journal-test", 3)

    from rtrrl.config import load_params

    best = load_params(ROOT / "params.yaml", tmp_path / "journal-test_best.yaml")  # a valid profile
    assert 1e-7 <= best.finetune.actor_lr <= 1e-4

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
