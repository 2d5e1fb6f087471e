"""What grid.py and bayes.py share: options, storage, worker processes, results.

Several worker processes attach to one study (spawned, never forked after JAX is imported), each with its
own sampler seed and core. Default storage: a journal file under sweeps/results/; `--storage` takes an RDB
URL (PostgreSQL for several machines: postgresql+psycopg2://user@host/db). A study resumes by name.
"""

from __future__ import annotations

import argparse
import hashlib
import multiprocessing as mp
import sys
from pathlib import Path

import optuna
import yaml

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]
FINISHED = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL, optuna.trial.TrialState.PRUNED)


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", default=None, help="profile name (experiments/profiles/NAME.yaml) or YAML file "
                   "applied on top of params.yaml")
    p.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    p.add_argument("--study-name", default=None, help="resume a study by its name")
    p.add_argument("--storage", default=None, help="RDB URL or a .journal file; default: sweeps/results/STUDY.journal")
    p.add_argument("--workers", type=int, default=1, help="worker processes on one study")
    p.add_argument("--seeds-per-trial", type=int, default=None, help="default: all seeds of the profile")
    p.add_argument("--cell", default="lru")
    p.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints/pretrain",
                   help="pretrained models, as the pipeline's pretrain stage writes them")
    p.add_argument("--best-out", type=Path, default=None, help="YAML of the best parameters (a profile)")
    return p


def profile_path(profile: str | None) -> Path | None:
    if profile is None:
        return None
    path = Path(profile)
    return path if path.suffix in (".yaml", ".yml") else ROOT / "experiments/profiles" / f"{profile}.yaml"


def load(args):
    from rtrrl.config import ConfigError, load_params

    try:
        return load_params(args.params, profile_path(args.profile))
    except ConfigError as err:
        sys.exit(f"error: {err}")


def storage(url: str | None, study_name: str):
    """An RDB URL, a `*.journal` file path, or None for sweeps/results/<study>.journal."""
    if url and not url.endswith(".journal"):
        return optuna.storages.RDBStorage(url, heartbeat_interval=60, grace_period=180)
    from optuna.storages.journal import JournalFileBackend

    path = Path(url) if url else RESULTS / f"{study_name}.journal"
    path.parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(JournalFileBackend(str(path)))


def split(total: int, workers: int) -> list[int]:
    base, extra = divmod(total, workers)
    return [base + (i < extra) for i in range(workers)]


def run_workers(worker, args, remaining: int):
    """Run `worker(args, index, n_trials)` in `args.workers` spawned processes (in-process for one)."""
    from rtrrl.tracking import ensure_experiment, parent_run

    ensure_experiment()  # the database and the experiment exist before parallel writers start
    parent_run(f"sweep:{args.study_name}", group_of(args.study_name))
    shares = [n for n in split(remaining, max(args.workers, 1)) if n > 0]
    if len(shares) <= 1:
        if shares:
            worker(args, 0, shares[0])
        return
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=worker, args=(args, i, n)) for i, n in enumerate(shares)]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join()
    bad = [p.exitcode for p in procs if p.exitcode != 0]
    if bad:
        sys.exit(f"error: {len(bad)} worker(s) exited with {bad}")


def finished_trials(study) -> int:
    return len(study.get_trials(deepcopy=False, states=FINISHED))


def group_of(study_name: str) -> str:
    return hashlib.sha256(study_name.encode()).hexdigest()[:12]


def print_trial(study, trial):
    value = "—" if trial.value is None else f"{trial.value:.2f}"
    best = "" if trial.state != optuna.trial.TrialState.COMPLETE else f"  (best {study.best_value:.2f})"
    print(f"[{study.study_name}] trial {trial.number}: {trial.state.name} value {value} {trial.params}{best}",
          flush=True)


def write_best(study, path: Path | None) -> Path | None:
    complete = [t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        print("no completed trial: no best parameters")
        return None
    best = max(complete, key=lambda t: t.value)
    path = path or RESULTS / f"{study.study_name}_best.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (f"# Best trial {best.number} of study '{study.study_name}' (objective {best.value:.3f}).\n"
              f"# Use it as a profile: python experiments/profile.py {path}  or  --profile {path}\n")
    path.write_text(header + yaml.safe_dump({"finetune": dict(best.params)}, sort_keys=True))
    print(f"best: trial {best.number}, value {best.value:.3f}, params {best.params} -> {path}")
    return path


def worker_setup(index: int):
    from rtrrl.runtime import pin_to_one_core

    pin_to_one_core(index)
    optuna.logging.set_verbosity(optuna.logging.WARNING)


def objective_for(args, params, suggest):
    from objective import Diverged, run_trial  # noqa: F401 (Diverged is caught by optimize)

    seeds = params.seeds[: args.seeds_per_trial] if args.seeds_per_trial else params.seeds

    def objective(trial):
        values = suggest(trial)
        return run_trial(trial, params, values, cell=args.cell, seeds=seeds, checkpoints=args.checkpoints,
                         group=group_of(trial.study.study_name))

    return objective

