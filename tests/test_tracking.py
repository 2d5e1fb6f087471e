"""MLflow runs on a real SQLite store: the git commit and the DVC stage as tags, a timestamp per metric step, a
sweep trial's laps written as they end."""

import subprocess
import time
from pathlib import Path

import pytest

from rtrrl import tracking

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """One SQLite store for the module (creating one costs ~5 s of schema migrations)."""
    folder = tmp_path_factory.mktemp("mlflow")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{folder / 'mlflow.db'}")
        mp.setenv("DVC_ROOT", str(ROOT))
        mp.delenv("DVC_STAGE", raising=False)
        import mlflow

        yield mlflow.MlflowClient(tracking.tracking_uri())


def logged_run(client, **metrics_kwargs):
    with tracking.child_run("test", "g", "child") as run:
        for step in range(5):
            run.log_metrics({"x": float(step)}, step=step, **metrics_kwargs)
    return client.get_run(run.run_id)


def test_runs_carry_the_git_commit_and_the_dvc_stage(store, monkeypatch):
    monkeypatch.setenv("DVC_STAGE", "pretrain@lru-0")
    run = logged_run(store)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    assert run.data.tags["mlflow.source.git.commit"] == head and len(head) == 40
    assert run.data.tags["dvc.stage"] == "pretrain@lru-0"
    parent = store.get_run(run.data.tags["mlflow.parentRunId"])
    assert parent.data.tags["mlflow.source.git.commit"] == head


def test_a_tree_that_is_no_git_checkout_logs_without_a_commit(store, monkeypatch, tmp_path):
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))  # the code's root, and not a git checkout
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))
    run = logged_run(store)
    assert "mlflow.source.git.commit" not in run.data.tags and "dvc.stage" not in run.data.tags
    assert run.info.status == "FINISHED"


def test_each_metric_step_keeps_its_own_timestamp(store, monkeypatch):
    with monkeypatch.context() as frozen:
        frozen.setattr(time, "time", lambda: 1.7e9)  # five steps within one millisecond
        run = logged_run(store)
    history = sorted(store.get_metric_history(run.info.run_id, "x"), key=lambda m: m.step)
    stamps = [m.timestamp for m in history]
    assert [m.step for m in history] == list(range(5)) and stamps == sorted(set(stamps)), stamps
    t0 = time.time() - 3600
    with tracking.child_run("test", "g", "explicit") as explicit:
        for step in range(3):
            explicit.log_metrics({"x": float(step), "y": 1.0}, step=step, timestamp=t0 + 60 * step)
    for key in ("x", "y"):
        history = sorted(store.get_metric_history(explicit.run_id, key), key=lambda m: m.step)
        assert [m.timestamp for m in history] == [int(1000 * (t0 + 60 * s)) for s in range(3)]


def test_a_sweep_trial_writes_each_lap_as_it_ends(store):
    """A SIGKILLed trial never reaches the end of its run: its laps must be in the store already."""
    import optuna

    from sweeps.objective import report_lap

    trial = optuna.create_study().ask()
    with tracking.child_run("sweep:test", "g", "trial-0") as run:
        for lap in range(2):
            report_lap(trial, run, 0, {"lap": lap, "return": 1.5, "mean_skipped": 0, "mean_restored": 0})
            assert len(store.get_metric_history(run.run_id, "seed0.lap_return")) == lap + 1


def _parent_after(barrier, results, groups):
    for group in groups:
        barrier.wait()  # all processes look for the parent at once, before any has created one
        results.put((group, tracking.parent_run("race", group)))


def test_processes_that_create_a_stages_parent_at_once_all_take_one(store):
    """The matrix members of experiments/repro.py start side by side: one parent run per stage and group."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # the children inherit MLFLOW_TRACKING_URI from the fixture's environment
    groups = [f"racing-{i}" for i in range(6)]  # several rounds: a race that is lost now and then shows up
    barrier, results = ctx.Barrier(4), ctx.Queue()
    procs = [ctx.Process(target=_parent_after, args=(barrier, results, groups)) for _ in range(4)]
    for proc in procs:
        proc.start()
    taken = [results.get(timeout=120) for _ in range(len(procs) * len(groups))]
    for proc in procs:
        proc.join()
    for group in groups:
        ids = [run_id for g, run_id in taken if g == group]
        query = f"tags.`rtrrl.stage` = 'race' and tags.`rtrrl.group` = '{group}'"
        active = store.search_runs([tracking.ensure_experiment()], filter_string=query)
        assert len(set(ids)) == 1 and [r.info.run_id for r in active] == ids[:1], (group, ids, active)
        assert tracking.parent_run("race", group) == ids[0]


def test_stage_seconds_are_the_wall_time_of_each_finished_child_run_of_the_group(store):
    """What `experiments/repro.py` prints per stage: a run's start to its end, failed runs and parents left out."""
    with tracking.child_run("timed", "timing-group", "a"):
        time.sleep(0.3)
    with tracking.child_run("timed", "timing-group", "b"):
        pass
    with pytest.raises(RuntimeError), tracking.child_run("timed", "timing-group", "failed"):
        raise RuntimeError("a failed member")
    seconds = tracking.stage_seconds("timing-group")
    assert list(seconds) == ["timed"] and len(seconds["timed"]) == 2
    assert max(seconds["timed"]) >= 0.3 and min(seconds["timed"]) < 0.3
    assert tracking.stage_seconds("no-such-group") == {}


def test_the_experiment_opens_on_its_runs_and_a_parent_ends_with_its_children_and_their_medians(store):
    """MLflow 3's UI opens an experiment without the kind tag on its GenAI view; runs are named STAGE/NAME; a parent
    runs while a child runs, ends when the last one ends and carries the median of each metric over its children."""
    experiment = store.get_experiment(tracking.ensure_experiment())
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    with tracking.child_run("summary", "summary-group", "lru-0") as first:
        first.log_metrics({"return": 1.0}, step=0)
        first.log_metrics({"return": 10.0}, step=1)  # the last lap's is the run's
        parent = store.get_run(store.get_run(first.run_id).data.tags["mlflow.parentRunId"])
        assert parent.info.status == "RUNNING" and parent.info.run_name == "summary"
    with tracking.child_run("summary", "summary-group", "lru-1") as second:
        second.log_metrics({"return": 20.0, "steps": 5.0})
    killed = store.create_run(experiment.experiment_id, run_name="summary/lru-2",  # a run killed by SIGKILL ...
                              tags={"mlflow.parentRunId": parent.info.run_id}).info.run_id
    assert store.get_run(killed).info.status == "RUNNING"
    with tracking.child_run("summary", "summary-group", "lru-2") as rerun:  # ... and the rerun that replaced it
        rerun.log_metrics({"return": 40.0})
    stopped = tracking.child_run("summary", "summary-group", "lru-3", stopped_by=(KeyError,))
    with pytest.raises(KeyError), stopped as cut:
        cut.log_metrics({"return": -99.0})
        raise KeyError("pruned")  # a stopped run (a pruned trial) is KILLED and left out of the medians
    assert store.get_run(cut.run_id).info.status == "KILLED"
    parent = store.get_run(parent.info.run_id)
    assert [store.get_run(r.run_id).info.run_name for r in (first, second, rerun)] == [
        "summary/lru-0", "summary/lru-1", "summary/lru-2"]
    assert parent.info.status == "FINISHED" and parent.info.end_time == store.get_run(cut.run_id).info.end_time
    assert parent.data.metrics == {"return": 20.0, "steps": 5.0, "children_finished": 3, "children_failed": 0,
                                   "children_stopped": 1}
