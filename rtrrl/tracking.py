"""MLflow tracking: one parent run per stage (or sweep), one child run per seed.

The experiment says it is a model-training one (tag `mlflow.experimentKind` = custom_model_development), so MLflow
3's UI opens it on its runs table, not on its GenAI traces view. A child run's name says its stage
(`finetune/lru-0`, `sweep:STUDY/trial-3`). A parent run is RUNNING while one of its children runs and ends when its
last child ends (`refresh_parent`), with the children's summary: per metric, the median over its finished children of
each one's last value, and the numbers of children finished, failed and stopped (a pruned trial); of several
children of one name (a rerun after a kill) only the latest counts.

The tracking URI is `MLFLOW_TRACKING_URI` if set, else SQLite at the repository root (`mlflow.db`), with
artifacts under `mlartifacts/` there (absolute paths, fixed when the experiment is created). The database
and the experiment are created once, before any parallel writer (`ensure_experiment`). Metrics are
buffered and written with `log_batch` (a `log_metric` per value costs ~5 ms on SQLite), each step with its
own timestamp: `Run.flush` writes the buffer now (a sweep trial does after each lap, so that a killed trial
keeps its laps), else it is written at 900 values and when the run ends. Every run carries the git commit
of the code (`mlflow.source.git.commit`, absent outside a git checkout) and, under `dvc repro`, the DVC
stage (`dvc.stage`, e.g. `pretrain@lru-0`).
"""

from __future__ import annotations

import os
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

EXPERIMENT = "rtrrl"
#: MLflow 3's experiment kind (an experiment tag its UI reads): a model-training experiment opens on its runs
#: (without it, an experiment with no traces opens on the GenAI "send your first trace" page).
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}


def repo_root() -> Path:
    if "DVC_ROOT" in os.environ:
        return Path(os.environ["DVC_ROOT"])
    try:
        out = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True)
        return Path(out.stdout.strip())
    except (subprocess.CalledProcessError, FileNotFoundError):
        return Path.cwd()


def git_commit(folder: Path) -> str | None:
    """HEAD's commit of the git checkout at `folder`; None if it is none (or git is missing)."""
    try:
        out = subprocess.run(["git", "-C", str(folder), "rev-parse", "--verify", "HEAD"], capture_output=True,
                             text=True, check=True)
    except (subprocess.CalledProcessError, FileNotFoundError):
        return None
    return out.stdout.strip()


def source_tags() -> dict:
    """The code's git commit and the DVC stage running it, where known."""
    tags = {"mlflow.source.git.commit": git_commit(repo_root()), "dvc.stage": os.environ.get("DVC_STAGE")}
    return {k: v for k, v in tags.items() if v}


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{(repo_root() / 'mlflow.db').resolve()}"


def _client():
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    return mlflow.MlflowClient(tracking_uri())


def ensure_experiment(name: str = EXPERIMENT) -> str:
    """Create the database and the experiment if needed; returns the experiment id."""
    client = _client()
    found = client.get_experiment_by_name(name)
    if found is not None:
        for key, value in EXPERIMENT_KIND.items():  # an experiment made before the tag was set
            if found.tags.get(key) != value:
                client.set_experiment_tag(found.experiment_id, key, value)
        return found.experiment_id
    artifacts = (repo_root() / "mlartifacts").resolve()
    artifacts.mkdir(parents=True, exist_ok=True)
    try:
        return client.create_experiment(name, artifact_location=artifacts.as_uri(), tags=EXPERIMENT_KIND)
    except Exception:  # another process created it first
        return client.get_experiment_by_name(name).experiment_id


def _stringify(value):
    return ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)


class Run:
    """One MLflow run with buffered metrics."""

    def __init__(self, client, run_id: str):
        self.client, self.run_id, self._metrics, self._last_ms = client, run_id, [], {}

    def log_params(self, params: dict):
        from mlflow.entities import Param

        items = [Param(k, _stringify(v)[:6000]) for k, v in params.items()]
        for i in range(0, len(items), 100):
            self.client.log_batch(self.run_id, params=items[i : i + 100])

    def log_metrics(self, metrics: dict, step: int = 0, timestamp: float | None = None):
        """Buffer `metrics` at `step`, stamped `timestamp` (seconds since the epoch) or now; a metric's "now"
        stamps strictly increase (by 1 ms where its steps come faster)."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        for k, v in metrics.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                ms = int(timestamp * 1000) if timestamp is not None else max(now, self._last_ms.get(k, -1) + 1)
                self._last_ms[k] = ms
                self._metrics.append(Metric(k, float(v), ms, int(step)))
        if len(self._metrics) >= 900:
            self.flush()

    def set_tags(self, tags: dict):
        for k, v in tags.items():
            self.client.set_tag(self.run_id, k, _stringify(v))

    def log_artifact(self, path: Path, folder: str | None = None):
        if Path(path).exists():
            self.client.log_artifact(self.run_id, str(path), folder)

    def flush(self):
        """Write the buffered metrics (one `log_batch` per 1000)."""
        for i in range(0, len(self._metrics), 1000):
            self.client.log_batch(self.run_id, metrics=self._metrics[i : i + 1000])
        self._metrics = []


@contextmanager
def _store_lock():
    """Hold an exclusive lock on `<database>.lock` while the store is a SQLite file (nothing otherwise)."""
    uri = tracking_uri()
    if not uri.startswith("sqlite:///"):
        yield
        return
    import fcntl

    with open(uri[len("sqlite:///"):] + ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def parent_run(stage: str, group: str) -> str:
    """The id of the parent run for `stage` in `group` (e.g. a pipeline's params hash), created once.

    Processes that look at the same time (the matrix members of `experiments/repro.py`, sweep workers) find
    or create it under a file lock on a SQLite store. On a tracking server, where there is no lock, each may
    create one: each then takes the oldest it sees (start time, then id) and deletes its own."""
    client = _client()
    experiment = ensure_experiment()
    query = f"tags.`rtrrl.stage` = '{stage}' and tags.`rtrrl.group` = '{group}' and tags.`rtrrl.parent` = 'true'"

    def oldest():
        found = client.search_runs([experiment], filter_string=query, max_results=100)
        return min(found, key=lambda r: (r.info.start_time, r.info.run_id)).info.run_id if found else None

    with _store_lock():
        if (existing := oldest()) is not None:
            return existing
        run = client.create_run(experiment, run_name=stage, tags={"rtrrl.stage": stage, "rtrrl.group": group,
                                                                  "rtrrl.parent": "true", **source_tags()})
        chosen = oldest()
    if chosen != run.info.run_id:
        client.delete_run(run.info.run_id)
    return chosen


def refresh_parent(parent: str, client=None) -> None:
    """The parent run `parent` after a change of its children (see the module docstring): RUNNING while one runs,
    else FINISHED (FAILED when none finished, or there is none) and ended when the last one ended, with their summary
    metrics."""
    from mlflow.entities import Metric

    client = client or _client()
    experiment = client.get_run(parent).info.experiment_id
    with _store_lock():
        found = client.search_runs([experiment], filter_string=f"tags.`mlflow.parentRunId` = '{parent}'",
                                   max_results=50_000)
        latest = {}
        for run in sorted(found, key=lambda r: (r.info.start_time, r.info.run_id)):
            latest[run.info.run_name] = run  # a rerun after a kill replaces the killed run
        runs = list(latest.values())
        finished = [r for r in runs if r.info.status == "FINISHED"]
        now = int(time.time() * 1000)
        summary = {"children_finished": len(finished), "children_failed": sum(r.info.status == "FAILED" for r in runs),
                   "children_stopped": sum(r.info.status == "KILLED" for r in runs)}
        for key in sorted({k for r in finished for k in r.data.metrics} - set(summary)):
            values = sorted(r.data.metrics[key] for r in finished if key in r.data.metrics)
            mid = len(values) // 2
            summary[key] = values[mid] if len(values) % 2 else (values[mid - 1] + values[mid]) / 2.0
        metrics = [Metric(k, float(v), now, 0) for k, v in summary.items()]
        for i in range(0, len(metrics), 1000):
            client.log_batch(parent, metrics=metrics[i : i + 1000])
        if any(r.info.status == "RUNNING" for r in runs):
            client.update_run(parent, status="RUNNING")
        else:  # no child at all (a sweep stopped before its first trial logged): FAILED, ended now
            client.set_terminated(parent, "FINISHED" if finished else "FAILED",
                                  end_time=max((r.info.end_time or now for r in runs), default=now))


def fail_children(stage: str, group: str, **tags) -> int:
    """Mark FAILED the RUNNING child runs of the stage's parent whose tags are `tags` (runs of a process that was
    killed: a sweep trial's worker); returns how many."""
    client = _client()
    parent = parent_run(stage, group)
    match = "".join(f" and tags.`{k}` = '{v}'" for k, v in tags.items())
    query = f"tags.`mlflow.parentRunId` = '{parent}' and attributes.status = 'RUNNING'{match}"
    runs = client.search_runs([ensure_experiment()], filter_string=query, max_results=1000)
    for run in runs:
        client.set_terminated(run.info.run_id, "FAILED")
    if runs:
        refresh_parent(parent, client)
    return len(runs)


@contextmanager
def child_run(stage: str, group: str, name: str, params: dict | None = None, tags: dict | None = None,
              stopped_by: tuple[type[BaseException], ...] = ()):
    """A child run `STAGE/NAME` under the stage's parent; KILLED if the body raises one of `stopped_by` (a pruned
    sweep trial), FAILED if it raises anything else (an interrupt too), FINISHED otherwise; the parent follows
    (`refresh_parent`)."""
    client = _client()
    parent = parent_run(stage, group)
    experiment = ensure_experiment()
    all_tags = {"mlflow.parentRunId": parent, "rtrrl.stage": stage, "rtrrl.group": group, **source_tags(),
                **(tags or {})}
    created = client.create_run(experiment, run_name=f"{stage}/{name}",
                                tags={k: _stringify(v) for k, v in all_tags.items()})
    client.update_run(parent, status="RUNNING")
    run = Run(client, created.info.run_id)
    if params:
        run.log_params(params)
    status = "FAILED"
    try:
        yield run
        status = "FINISHED"
    except stopped_by:
        status = "KILLED"
        raise
    finally:
        run.flush()
        client.set_terminated(run.run_id, status)
        refresh_parent(parent, client)


def stage_seconds(group: str) -> dict[str, list[float]]:
    """{stage: wall seconds of each of its finished child runs in `group`}, the stage's own work (from the
    run's start to its end; the process's start-up is not in it)."""
    client = _client()
    query = f"tags.`rtrrl.group` = '{group}' and attributes.status = 'FINISHED'"
    seconds: dict[str, list[float]] = {}
    for run in client.search_runs([ensure_experiment()], filter_string=query, max_results=50_000):
        if run.data.tags.get("rtrrl.parent") != "true" and run.info.end_time:
            stage = run.data.tags.get("rtrrl.stage", "?")
            seconds.setdefault(stage, []).append((run.info.end_time - run.info.start_time) / 1000.0)
    return dict(sorted(seconds.items()))
