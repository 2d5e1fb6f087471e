"""What grid.py and bayes.py share: options, storage, worker processes, results.

Several worker processes attach to one study (spawned, never forked after JAX is imported), each with its
own sampler seed and core. Default storage: a journal file under sweeps/results/; `--storage` takes an RDB
URL (PostgreSQL for several machines: postgresql+psycopg2://user@host/db). A study resumes by name.

A killed worker's trial is failed and queued again (`RETRY`, at most `MAX_RETRY` times; a trial that a retry
replaced does not count towards the study's trials). Workers are always processes of their own, so a killed
one never takes the driver with it. Each trial records its worker (host, pid namespace, pid and the trial's
number); the driver fails the RUNNING trials whose worker on this host is gone, after a round of workers in
which one was killed (then a new round runs the rest) and whenever a sweep starts, so rerunning the sweep
command recovers a study whose whole sweep was killed. The journal has no heartbeat; on an RDB, Optuna's
heartbeat also fails the trials of workers lost on other machines (no beat for `GRACE_PERIOD` seconds). The MLflow
run of a trial whose worker was killed is failed with it.

A sweep says first what it runs on (`describe_line`): the study, the profile that params.yaml holds (and
--profile's on top), the steps per lap and the laps per trial; the default study name says the profile and the steps
per lap too (bayes-lru-smoke-40steps), so that studies on other settings never mix. SIGINT (Ctrl-C, or `kill -INT`
of the sweep) stops it cleanly: the workers stop their trials at the next lap (killed if that takes more than
`STOP_GRACE_S`), the running trials and their MLflow runs are failed and the trials queued again, and the sweep ends
with one line and exit code 130; rerunning the same command goes on.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import logging
import multiprocessing as mp
import os
import re
import signal
import socket
import sys
import threading
import warnings
from pathlib import Path

import optuna
import yaml
from optuna.exceptions import ExperimentalWarning, UpdateFinishedTrialError
from optuna.trial import TrialState

from experiments.profiles import add_profile_argument, profile_file
from rtrrl.cli import add_set_argument, with_overrides
from rtrrl.outputs import CARRACING_OUTPUTS

warnings.filterwarnings("ignore", category=ExperimentalWarning)  # heartbeat and retry are experimental

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]
CHECKPOINTS = ROOT / CARRACING_OUTPUTS.checkpoints()  # the swept task's (sweeps/objective.py)
FINISHED = (TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED)
PRETRAINING = ("demos", "model", "pretrain")  # the params sections that make a checkpoint
WORKER = "worker"  # user attribute of a trial: `worker_record` of the process running it
MAX_RETRY = 2
HEARTBEAT_INTERVAL, GRACE_PERIOD = 60, 180
RETRY = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=MAX_RETRY)
INTERRUPTED = "interrupted"  # user attribute of a trial that a SIGINT stopped
INTERRUPTED_EXIT = 130  # the exit code of an interrupted worker, and of the sweep (128 + SIGINT)
STOP_GRACE_S = 60  # after a SIGINT, a worker that has not ended by then (its lap did not) is killed


def parser(description: str) -> argparse.ArgumentParser:
    from sweeps.objective import OBJECTIVES

    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_profile_argument(p, "params.yaml (or --params)")
    p.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    add_set_argument(p)
    p.add_argument("--study-name", default=None, help="resume a study by its name")
    p.add_argument("--storage", default=None, help="RDB URL or a .journal file; default: sweeps/results/STUDY.journal")
    p.add_argument("--workers", type=int, default=1, help="worker processes on one study")
    p.add_argument("--seeds-per-trial", type=int, default=None, help="default: all seeds of the profile")
    p.add_argument("--draws", type=draws_count, default=1,
                   help="noise draws per seed and trial (noise seed s + 100·d, the same in every trial; "
                        "sweeps/objective.py): each trial costs `draws` times as much and is judged on all of them")
    p.add_argument("--cell", default="lru")
    p.add_argument("--objective", choices=OBJECTIVES, default="paired",
                   help="what a trial maximises over its seeds' evaluation episodes (sweeps/objective.py): the median "
                        "of after − before per episode, or the median after (the studies published before 2026-12-21)")
    p.add_argument("--checkpoints", type=Path, default=CHECKPOINTS,
                   help="pretrained models, as the pipeline's pretrain stage writes them")
    p.add_argument("--best-out", type=Path, default=None, help="YAML of the best parameters (a profile)")
    p.add_argument("--publish-dir", type=Path, default=None,
                   help="where the study's committed files go (sweeps/publish.py); default "
                        "experiments/studies/archive/, in the study's folder DATE_STUDY")
    return p


def draws_count(text: str) -> int:
    from sweeps.objective import MAX_DRAWS

    value = int(text)
    if not 1 <= value <= MAX_DRAWS:
        raise argparse.ArgumentTypeError(f"--draws must be in 1 … {MAX_DRAWS}, got {value}")
    return value


def load(args):
    """params.yaml (or --params), the profile on top, then --set."""
    from rtrrl.config import ConfigError, load_params

    try:
        return with_overrides(load_params(args.params, args.profile and profile_file(args.profile)), args.overrides)
    except ConfigError as err:
        sys.exit(f"error: {err}")


def trial_seeds(args, params) -> list[int]:
    return params.seeds[: args.seeds_per_trial] if args.seeds_per_trial else params.seeds


def make_checkpoints_command(cell: str, seeds: list[int], profile: str | None, same_pretraining: bool) -> str:
    """The pipeline's pretrain stages for `seeds`, under the profile's settings where they differ."""
    repro = "dvc repro " + " ".join(f"pretrain@{cell}-{seed}" for seed in seeds)
    return repro if same_pretraining else f"python experiments/profile.py {profile} && {repro}"


def profile_of(args, params, overrides: bool = True) -> str:
    """What the sweep runs on: the profile params.yaml (--params) holds, with --profile's on top ("paper",
    "smoke", "paper+capped_shaped", "smoke, edited"), and " with --set" when `overrides` and --set is given."""
    from experiments.profiles import profile_label
    from rtrrl.config import ConfigError, load_params

    try:
        base = profile_label(args.params, load_params(args.params))
    except ConfigError:
        base = Path(args.params).name
    return (base + (f"+{Path(args.profile).stem}" if args.profile else "")
            + (" with --set" if overrides and args.overrides else ""))


def default_study_name(kind: str, args, params) -> str:
    """KIND-CELL-PROFILE-NSTEPS, e.g. bayes-lru-smoke-40steps: a study on other settings has another name."""
    profile = re.sub(r"[^A-Za-z0-9_.+-]+", "-", profile_of(args, params, overrides=False)).strip("-")
    return f"{kind}-{args.cell}-{profile}-{params.env.lap_steps}steps"


def describe_line(args, params) -> str:
    """A sweep's first line: the study and what its trials run."""
    return (f"study {args.study_name}: profile {profile_of(args, params)} ({args.params}"
            f"{', --profile ' + args.profile if args.profile else ''}), {params.env.lap_steps} steps per lap, "
            f"{params.finetune.laps} laps per trial and seed, cell {args.cell}, seeds {trial_seeds(args, params)}")


def check_checkpoints(args, params):
    """Stop before any worker starts if a checkpoint that the trials fine-tune is missing."""
    from experiments.estimate import duration, seconds
    from rtrrl.config import load_params
    from sweeps.objective import checkpoint_path

    seeds = [s for s in trial_seeds(args, params) if not checkpoint_path(args.checkpoints, args.cell, s).exists()]
    if not seeds:
        return
    base = load_params(args.params)
    same = all(getattr(base, name) == getattr(params, name) for name in PRETRAINING)
    files = ", ".join(str(checkpoint_path(args.checkpoints, args.cell, s)) for s in seeds)
    note = "" if args.checkpoints.resolve() == CHECKPOINTS else f" (it writes {CHECKPOINTS}/)"
    took = duration(seconds(params, ["check_params", "demos", *(f"pretrain@{args.cell}-{s}" for s in seeds)]))
    sys.exit(f"error: checkpoint(s) missing: {files}; make them with: "
             f"{make_checkpoints_command(args.cell, seeds, args.profile, same)}{note}, {took} on one core")


def clone_digests(args, params) -> dict[str, str]:
    """{checkpoint file name: `weights_digest`} of the clones that the trials fine-tune."""
    from rtrrl.checkpoint import weights_digest
    from sweeps.objective import checkpoint_path

    paths = [checkpoint_path(args.checkpoints, args.cell, seed) for seed in trial_seeds(args, params)]
    return {path.name: weights_digest(path) for path in paths}


def check_clones(study, digests: dict[str, str]):
    """All trials of a study fine-tune the same clones: a study records their digests when it first starts
    and refuses to resume on others. Behaviour cloning rebuilt on another CPU model gives other weights (XLA
    compiles other kernels), and trials on two sets of clones would be compared as if they were one."""
    stored = study.user_attrs.get("clones")
    if stored is None:
        study.set_user_attr("clones", digests)
        return
    other = sorted(name for name in stored.keys() | digests.keys() if stored.get(name) != digests.get(name))
    if other:
        detail = "; ".join(f"{name} weights {stored.get(name)} in the study, {digests.get(name)} here"
                           for name in other)
        sys.exit(f"error: study {study.study_name} fine-tunes other clones: {detail}. Resume it with the checkpoints "
                 f"it started with, or start a new study (--study-name) on these")


def storage(url: str | None, study_name: str):
    """An RDB URL, a `*.journal` file path, or None for sweeps/results/<study>.journal."""
    if url and not url.endswith(".journal"):
        return optuna.storages.RDBStorage(url, heartbeat_interval=HEARTBEAT_INTERVAL, grace_period=GRACE_PERIOD,
                                          heartbeat_stale_trial_callback=RETRY)
    from optuna.storages.journal import JournalFileBackend

    path = Path(url) if url else RESULTS / f"{study_name}.journal"
    path.parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(JournalFileBackend(str(path)))


def split(total: int, workers: int) -> list[int]:
    base, extra = divmod(total, workers)
    return [base + (i < extra) for i in range(workers)]


class _NoInterruptTraceback(logging.Filter):
    """Optuna logs a trial that a SIGINT stopped with the whole traceback and a second line ("Trial N failed with
    value None."): the sweep says it in one line instead."""

    def __init__(self):
        super().__init__()
        self.trials: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        words = record.getMessage().split()
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            self.trials.update(words[1:2])
            return False
        return not (words[:1] == ["Trial"] and words[1:2] and words[1] in self.trials and "failed with value" in
                    record.getMessage())


#: Set once this process has taken a SIGINT as the KeyboardInterrupt it acts on (`interruptible`).
_RECEIVED = threading.Event()


def interruptible():
    """The sweep's own process: make a SIGINT reach its code as a KeyboardInterrupt, even where the first one is
    swallowed: a KeyboardInterrupt raised inside a garbage-collector callback (JAX's `_xla_gc_callback`) is printed as
    "Exception ignored" and lost (measured: a process slept on until it was killed). Until the code has received it
    (`received`), the interrupt is raised again every second; afterwards further SIGINTs are ignored, so that the
    clean-up (failing the trials, ending their MLflow runs) is not cut short."""
    _RECEIVED.clear()
    asked = threading.Event()

    def on_sigint(signum, frame):
        if _RECEIVED.is_set():
            return
        asked.set()
        raise KeyboardInterrupt

    def insist():
        asked.wait()
        while not _RECEIVED.wait(1.0):  # a real signal to the main thread, so that a blocking call returns too
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)

    def unraisable(hook_args, default=sys.unraisablehook):
        if not isinstance(hook_args.exc_value, KeyboardInterrupt):  # a swallowed interrupt is raised again: no print
            default(hook_args)

    signal.signal(signal.SIGINT, on_sigint)
    sys.unraisablehook = unraisable
    threading.Thread(target=insist, daemon=True, name="interrupt-until-received").start()


def received():
    """This process acts on its SIGINT now (see `interruptible`)."""
    _RECEIVED.set()


def _worker_main(worker, args, index: int, n_trials: int):
    """A worker process: `worker(args, index, n_trials)`. A SIGINT only asks it to stop (`sweeps.stop.STOP`): the
    trial stops at its next lap boundary (`sweeps.stop.check_stop`), not inside a write to the journal or MLflow (an
    interrupt raised there broke the journal's lock file); Optuna fails it, `optimize` marks it `INTERRUPTED`, and
    the worker ends with `INTERRUPTED_EXIT`, without a traceback."""
    from sweeps.stop import STOP

    logging.getLogger("optuna.study._optimize").addFilter(_NoInterruptTraceback())
    signal.signal(signal.SIGINT, lambda signum, frame: STOP.set())
    try:
        worker(args, index, n_trials)
    except KeyboardInterrupt:
        sys.exit(INTERRUPTED_EXIT)


def stop(procs):
    """After a SIGINT: interrupt the workers that still run (a terminal sent theirs already; `kill -INT` of the
    sweep did not), wait `STOP_GRACE_S` for them to fail their trials, then kill what is left."""
    import time

    for proc in procs:
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE_S
    for proc in procs:
        proc.join(max(deadline - time.monotonic(), 0.0))
    for proc in procs:
        if proc.is_alive():
            proc.kill()
            proc.join()


def run_round(worker, args, remaining: int, on_interrupt=None) -> list[int]:
    """Run `worker(args, index, n_trials)` in `args.workers` spawned processes (one process even for one
    share, so that a killed worker leaves the driver alive); their exit codes (negative: killed by that signal).
    A SIGINT calls `on_interrupt()`, stops the workers (`stop`) and is raised again."""
    shares = [n for n in split(remaining, max(args.workers, 1)) if n > 0]
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_worker_main, args=(worker, args, i, n)) for i, n in enumerate(shares)]
    try:
        for proc in procs:
            proc.start()
        for proc in procs:
            proc.join()
    except KeyboardInterrupt:
        received()  # further SIGINTs (a second Ctrl-C) must not cut the clean-up short
        if on_interrupt is not None:
            on_interrupt()
        stop(procs)
        raise
    return [proc.exitcode for proc in procs]


def run_workers(worker, args, open_study, remaining):
    """Rounds of workers until `remaining(study)` is 0 or a round ends without a killed worker; after a kill,
    the dead workers' trials are failed and queued again. A worker that exits with an error stops the sweep; a
    SIGINT too, after its trials were failed and queued again (`interrupted`)."""
    from rtrrl.tracking import ensure_experiment, parent_run, refresh_parent

    ensure_experiment()  # the database and the experiment exist before parallel writers start
    parent = parent_run(f"sweep:{args.study_name}", group_of(args.study_name))
    running: set[int] = set()  # the trials that ran when a SIGINT came

    def note_running():
        running.update(t.number for t in open_study(args).get_trials(deepcopy=False, states=(TrialState.RUNNING,)))

    interruptible()
    try:
        while (left := remaining(open_study(args))) > 0:
            codes = run_round(worker, args, left, on_interrupt=note_running)
            if any(code == INTERRUPTED_EXIT for code in codes):  # a SIGINT that reached the workers only
                raise KeyboardInterrupt
            if any(code > 0 for code in codes):
                sys.exit(f"error: {sum(code != 0 for code in codes)} worker(s) exited with {codes}")
            if all(code == 0 for code in codes):
                return
            print(f"{sum(code < 0 for code in codes)} worker(s) killed (exit codes {codes}): a new round runs the "
                  "rest", flush=True)
            fail_dead_workers(open_study(args), args)
    except KeyboardInterrupt:
        received()
        interrupted(open_study(args), args, running)
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        refresh_parent(parent)


def interrupted(study, args, running=()):
    """The end of an interrupted sweep: the trials it stopped (`running` when the SIGINT came, and those their
    workers marked `INTERRUPTED`) failed, with their MLflow runs, and queued again; one line; exit code 130."""
    failed = fail_dead_workers(study, args, quiet=True, stopped=set(running))
    which = f"trial(s) {', '.join(map(str, failed))} failed and queued again" if failed else "no trial was running"
    print(f"[{study.study_name}] interrupted: {which}; {finished_trials(study)} trials finished. Run the same command "
          "to go on.", flush=True)
    sys.exit(INTERRUPTED_EXIT)


def optimize(study, objective, n_trials: int, catch=()):
    """`study.optimize`, each trial first recording its worker (`worker_record`); a trial that a SIGINT stops is
    marked `INTERRUPTED` (with its number: a retry inherits its user attributes; Optuna fails it) and the interrupt
    goes on up."""

    from sweeps.stop import check_stop

    def recorded(trial):
        trial.set_user_attr(WORKER, worker_record(trial.number))
        try:
            check_stop()  # asked to stop before this trial began
            return objective(trial)
        except KeyboardInterrupt:
            trial.set_user_attr(INTERRUPTED, trial.number)
            raise

    study.optimize(recorded, n_trials=n_trials, catch=catch, callbacks=[print_trial, lambda study, trial: check_stop()])


def worker_record(trial_number: int) -> dict:
    """This process as the worker of trial `trial_number`: host, pid namespace (a container has its own), pid."""
    return {"host": socket.gethostname(), "pid_ns": os.readlink("/proc/self/ns/pid"), "pid": os.getpid(),
            "trial": trial_number}


def worker_alive(record: dict | None, trial_number: int) -> bool:
    """False only for a record of trial `trial_number` made in this host's pid namespace by a process that is
    gone. Any other record counts as alive: none yet, another host's or container's, or one inherited from
    the dead worker of the trial that this one retries (its trial number is not this trial's)."""
    here = worker_record(trial_number)
    if not record or any(record.get(key) != here[key] for key in ("host", "pid_ns", "trial")):
        return True
    try:
        os.kill(record["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a live process of another user
        pass
    return True


def fail_dead_workers(study, args=None, quiet: bool = False, stopped: set[int] = frozenset()) -> list[int]:
    """Fail the RUNNING trials whose worker is gone, and the MLflow runs of those trials (`args`: the sweep's), and
    queue each again (RETRY); so also the trials that a SIGINT stopped: marked `INTERRUPTED` by their worker, or
    in `stopped` (failed by Optuna, by whatever the interrupt raised, or still RUNNING). Returns their numbers."""
    trials = study.get_trials(deepcopy=False)
    replaced = {n for trial in trials for n in RETRY.retry_history(trial)}
    done = []
    for trial in trials:
        record = trial.user_attrs.get(WORKER)
        if trial.number in stopped and trial.state == TrialState.RUNNING:
            try:
                study.tell(trial.number, state=TrialState.FAIL)
            except (ValueError, UpdateFinishedTrialError):
                pass
            trial = study.get_trials(deepcopy=False)[trial.number]
        was_stopped = trial.number in stopped or trial.user_attrs.get(INTERRUPTED) == trial.number
        stopped_now = trial.state == TrialState.FAIL and was_stopped and trial.number not in replaced
        if not stopped_now:
            if trial.state != TrialState.RUNNING or worker_alive(record, trial.number):
                continue
            try:
                study.tell(trial.number, state=TrialState.FAIL)
            except (ValueError, UpdateFinishedTrialError):  # finished meanwhile, e.g. by Optuna's heartbeat
                continue
        retries = len(RETRY.retry_history(trial))
        RETRY(study, copy.deepcopy(trial))  # it appends to a shallow copy of the history: keep the cached trial's
        again = (f"queued again (retry {retries + 1} of {MAX_RETRY})" if retries < MAX_RETRY
                 else f"{MAX_RETRY} retries: not again")
        if args is not None:
            from rtrrl.tracking import fail_children

            fail_children(f"sweep:{study.study_name}", group_of(study.study_name), trial=str(trial.number))
        done.append(trial.number)
        if quiet:
            continue
        why = "interrupted" if stopped_now else f"its worker (pid {record['pid']} on {record['host']}) is gone"
        print(f"[{study.study_name}] trial {trial.number}: FAIL, {why}; {again}", flush=True)
    return done


def finished_trials(study) -> int:
    """Finished trials, not counting those that a retry replaced."""
    trials = study.get_trials(deepcopy=False)
    replaced = {n for trial in trials for n in RETRY.retry_history(trial)}
    return sum(trial.state in FINISHED and trial.number not in replaced for trial in trials)


def group_of(study_name: str) -> str:
    return hashlib.sha256(study_name.encode()).hexdigest()[:12]


def print_trial(study, trial):
    value = "—" if trial.value is None else f"{trial.value:.2f}"
    best = "" if trial.state != TrialState.COMPLETE else f"  (best {study.best_value:.2f})"
    print(f"[{study.study_name}] trial {trial.number}: {trial.state.name} value {value} {trial.params}{best}",
          flush=True)


def describe(study, kind: str, args, space: dict):
    """What sweeps/publish.py needs to know of a study, as its user attributes (set when a sweep starts). A
    resumed study keeps its objective: one with finished trials and none recorded used "median"."""
    stored = study.user_attrs.get("objective", "median" if finished_trials(study) else args.objective)
    if stored != args.objective:
        sys.exit(f"error: study {study.study_name} maximises the {stored!r} objective; resume it with "
                 f"--objective {stored}")
    draws = study.user_attrs.get("draws", 1 if finished_trials(study) else args.draws)
    if draws != args.draws:
        sys.exit(f"error: study {study.study_name} judges each trial on {draws} noise draw(s) per seed; resume it with "
                 f"--draws {draws}")
    for key, value in {"kind": kind, "cell": args.cell, "profile": args.profile, "space": space,
                       "seeds_per_trial": args.seeds_per_trial, "draws": args.draws, "objective": args.objective,
                       "overrides": args.overrides, "checkpoints": str(args.checkpoints)}.items():
        study.set_user_attr(key, value)


def write_best(study, path: Path | None) -> Path | None:
    complete = [t for t in study.get_trials(deepcopy=False) if t.state == TrialState.COMPLETE]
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


def run_sweep(main):
    """A sweep command's `main()`: Optuna says nothing at INFO level (the sweep prints its own lines; Optuna's
    "A new study created" and "Using an existing study" contradicted each other), a bad input (a checkpoint,
    params) is one `error:` line with exit code 1, and a SIGINT that reaches it outside the workers' rounds ends
    it with one line and exit code 130."""
    from experiments.common import ONE_LINE_ERRORS

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        main()
    except ONE_LINE_ERRORS as err:
        sys.exit(f"error: {err}")
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(INTERRUPTED_EXIT)


def worker_setup(index: int):
    from rtrrl.runtime import exit_with_parent, pin_to_one_core

    exit_with_parent()
    pin_to_one_core(index)
    optuna.logging.set_verbosity(optuna.logging.WARNING)


def objective_for(args, params, suggest):
    from sweeps.objective import run_trial

    seeds = trial_seeds(args, params)

    def objective(trial):
        values = suggest(trial)
        return run_trial(trial, params, values, cell=args.cell, seeds=seeds, checkpoints=args.checkpoints,
                         group=group_of(trial.study.study_name), objective=args.objective, draws=args.draws)

    return objective

