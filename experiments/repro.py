"""`dvc repro` with the matrix stages side by side on N cores, by DVC's own queue and run cache.

    python experiments/repro.py --jobs 2        # what `dvc repro` does, with 2 members at a time
    python experiments/repro.py --dry           # the members it would queue and how long they take, nothing else

1. `dvc repro` of the stages that no matrix member owns (the demonstrations), in the workspace.
2. One queued DVC experiment per member (one task's stages of one cell and seed: CELL-SEED for CarRacing's
   pretrain@CELL-SEED, evaluate_pretrained@CELL-SEED, ..., lt-CELL-SEED for LineTracking's) whose stages are not
   up to date: `dvc exp run --queue` with that member's stages as targets, the longest members first
   (experiments/estimate.py). `dvc queue start --jobs N`, once N members are queued, runs them side by side, each
   in a temporary copy of the workspace (the tracked files, with their uncommitted changes; untracked files
   are not copied), and every stage that finishes goes to DVC's run cache. Their MLflow runs go to the workspace's
   mlflow.db (DVC sets DVC_ROOT to the workspace), under one parent run per stage.
3. `dvc repro` in the workspace: each member's stages are restored from the run cache ("is cached -
   skipping run") and what needs all of them (the report) runs. `dvc repro` right after has nothing to do.

Its first line says how long the stages to run take (experiments/estimate.py), with --jobs N and one at a time.
A rerun after a change queues only the members whose stages changed; a killed run resumes: the stages that
finished are in the run cache, so the member's experiment restores them and runs the rest. The queued
experiments are removed once their outputs are in the workspace (`dvc exp show` stays clean). At the end it
prints the wall time of each stage's runs (from their MLflow child runs) and its own.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

PREFIX = "matrix-"  # the names of this command's queued experiments: matrix-MEMBER


def dvc_executable() -> str:
    """The dvc of this Python's environment (an activated or not virtual environment), else the one on PATH."""
    beside = Path(sys.executable).with_name("dvc")
    executable = str(beside) if beside.exists() else shutil.which("dvc")
    if executable is None:
        sys.exit("error: dvc is not installed: pip install -e . (README) installs it")
    return executable


def dvc(*args: str, capture: bool = True) -> str:
    result = subprocess.run([dvc_executable(), *args], capture_output=capture, text=True)
    if result.returncode != 0:
        detail = f"\n{result.stdout}{result.stderr}" if capture else ""
        sys.exit(f"error: `dvc {' '.join(args)}` failed with exit code {result.returncode}{detail}")
    return result.stdout if capture else ""


def members(stage_names: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """(stages outside the matrix, {member: its stages}) from `dvc stage list` names: a member is one task's
    stages of one (cell, seed), CELL-SEED for CarRacing and lt-CELL-SEED for LineTracking (a matrix stage is
    NAME@CELL-SEED or NAME@CELL-SEED-KIND: dvc.yaml's matrices list `cell` and `seed` first)."""
    from experiments.estimate import member_of

    shared, matrix = [], defaultdict(list)
    for name in stage_names:
        if "@" not in name:
            shared.append(name)
            continue
        item = name.split("@", 1)[1].split("-")
        if len(item) < 2 or not item[1].isdigit():
            sys.exit(f"error: matrix stage {name!r} in dvc.yaml: its matrix must start with `cell` and `seed`")
        matrix[member_of(name)].append(name)
    return shared, dict(matrix)


def upstream_of_matrix(shared: list[str], matrix: dict[str, list[str]]) -> list[str]:
    """The stages outside the matrix that no matrix stage leads to (`dvc dag --dot` edges): the inputs every
    member needs (demonstrations), not what needs the members (the report)."""
    edges = [tuple(part.strip().strip(";").strip('"') for part in line.split("->"))
             for line in dvc("dag", "--dot").splitlines() if "->" in line]
    downstream = {name for stages in matrix.values() for name in stages}
    while grown := {target for source, target in edges if source in downstream} - downstream:
        downstream |= grown
    return [name for name in shared if name not in downstream]


def changed_stages() -> set[str]:
    """The stages that `dvc repro` would run (their own deps, params or outputs changed, or never run)."""
    return set(json.loads(dvc("status", "--json") or "{}"))


def queue_status() -> dict[str, str]:
    """{experiment name: Queued | Running | Success | Failed} of this command's experiments."""
    status = {}
    for line in dvc("queue", "status").splitlines():
        fields = line.split()
        if len(fields) >= 4 and fields[1].startswith(PREFIX):
            status[fields[1]] = fields[-1]
    return status


def start_workers(jobs: int):
    """`dvc queue start --jobs N`: the workers missing, if any. Its output goes to /dev/null: a worker that it
    spawns inherits that output, so a call whose output was read returned only when the worker ended (2026-12-24:
    the paper profile's run queued its other 28 members only after its first 2 had finished and both workers had
    shut down, a worker stopping when its monitor finds the queue empty; and whoever read this command's output
    waited for the workers too). While waiting, a member queued with a core free starts them again."""
    started = subprocess.run([dvc_executable(), "queue", "start", "--jobs", str(jobs)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    if started.returncode != 0:
        sys.exit(f"error: `dvc queue start --jobs {jobs}` failed with exit code {started.returncode}")


def wait_for(names: list[str], poll_s: float, jobs: int) -> list[str]:
    """Block until every experiment in `names` has ended (starting the workers again when a member waits with
    fewer than `jobs` running); the ones that failed."""
    from tqdm import tqdm

    with tqdm(total=len(names), desc="matrix members", unit="member") as bar:
        while True:
            status = queue_status()
            running = sum(status.get(n) == "Running" for n in names)
            if running < jobs and any(status.get(n) == "Queued" for n in names):
                start_workers(jobs)
            ended = [n for n in names if status.get(n) in ("Success", "Failed")]
            bar.n = len(ended)
            bar.set_postfix(running=running)
            bar.refresh()
            if len(ended) == len(names):
                return [n for n in names if status[n] == "Failed"]
            time.sleep(poll_s)


def remove_experiments(names: list[str]):
    """Drop the queue entries and experiment refs of `names` (their outputs stay in the cache)."""
    if entries := [n for n in names if queue_status().get(n) not in (None, "Running")]:
        dvc("queue", "remove", *entries)
    if refs := [n for n in names if n in dvc("exp", "list", "--name-only").split()]:
        dvc("exp", "remove", *refs)


def stage_times() -> dict[str, list[float]]:
    """{stage: seconds of each finished MLflow child run} of the workspace's params.yaml."""
    from experiments.stage import group_of
    from rtrrl.tracking import stage_seconds

    return stage_seconds(group_of(Path("params.yaml")))


def timing_table(seconds: dict[str, list[float]], wall: float | None, jobs: int) -> str:
    """Markdown: per stage the runs timed, the median and the sum of their seconds; then this command's wall
    time (None: not run)."""
    lines = ["| stage | runs | median s | core-min |", "|---|---|---|---|"]
    for stage, values in seconds.items():
        lines.append(f"| {stage} | {len(values)} | {statistics.median(values):.0f} | {sum(values) / 60:.1f} |")
    total = sum(sum(v) for v in seconds.values()) / 60
    lines.append(f"| all stages | {sum(map(len, seconds.values()))} | | {total:.1f} |")
    if wall is not None:
        lines.append(f"\nwall {wall / 60:.1f} min with --jobs {jobs} (this command, the DVC runs included)")
    return "\n".join(lines)


def workspace_params():
    """The workspace's params.yaml, or exit with its error in one line."""
    from rtrrl.config import ConfigError, load_params

    try:
        return load_params(Path("params.yaml"))
    except ConfigError as err:
        sys.exit(f"error: {err}")


def time_line(params, stages: set[str], members: int, jobs: int) -> str:
    """How long the stages to run take (experiments/estimate.py), before they start."""
    from experiments.estimate import duration, seconds, with_jobs
    from experiments.profiles import profile_label

    total = seconds(params, stages)
    return (f"params.yaml (profile {profile_label(Path('params.yaml'), params)}): {len(stages)} stages to run, "
            f"{duration(with_jobs(params, total, jobs, members))} with --jobs {jobs} "
            f"({duration(total)} one stage at a time)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--jobs", type=int, default=2, help="matrix members run side by side (default 2)")
    parser.add_argument("--dry", action="store_true", help="print the members that would be queued, run nothing")
    parser.add_argument("--poll", type=float, default=5.0, help="seconds between looks at the queue")
    parser.add_argument("--times", action="store_true", help="print the wall time of each stage's finished runs "
                        "of this params.yaml (MLflow; a stopped run's too), run nothing")
    args = parser.parse_args(argv)
    started = time.time()
    if args.jobs < 1:
        sys.exit(f"error: --jobs must be ≥ 1, got {args.jobs}")
    if args.times:
        print(timing_table(stage_times(), None, args.jobs))
        return
    from experiments.estimate import seconds

    params = workspace_params()
    shared, matrix = members(dvc("stage", "list", "--name-only").split())
    changed = changed_stages()
    inputs = [name for name in upstream_of_matrix(shared, matrix) if name in changed]
    to_run = sum(bool(changed & set(stages)) for stages in matrix.values())
    print(time_line(params, changed, to_run, args.jobs), flush=True)
    if args.dry:
        print(f"inputs to make first: {', '.join(inputs) or 'none'} (the members are judged after them)")
    elif inputs:  # before the members, or each member's experiment would make them again
        dvc("repro", *inputs, capture=False)
        changed = changed_stages()
    todo = {key: stages for key, stages in matrix.items() if changed & set(stages)}
    # the longest members first (experiments/estimate.py), so that the last ones to start are short and no core
    # waits long on the other's last member
    todo = dict(sorted(todo.items(), key=lambda item: -seconds(params, changed & set(item[1]))))
    print(f"{len(todo)} of {len(matrix)} members (one task's stages of a cell and seed) to run: "
          f"{', '.join(todo) or 'none'}")
    if args.dry:
        return
    from rtrrl.tracking import ensure_experiment

    ensure_experiment()  # the MLflow database and experiment exist before parallel writers start
    names = []
    stale = queue_status()
    for key, stages in todo.items():
        name = PREFIX + key
        if stale.get(name) not in ("Queued", "Running"):  # else a killed run left it going: wait for it
            remove_experiments([name])
            dvc("exp", "run", "--queue", "--name", name, *stages)
        names.append(name)
        if len(names) == args.jobs:  # the workers start on the first members while the rest are queued
            start_workers(args.jobs)
    if names:
        start_workers(args.jobs)  # fewer members than jobs
        failed = wait_for(names, args.poll, args.jobs)
        if failed:
            sys.exit(f"error: {len(failed)} member(s) failed: {', '.join(failed)}; see `dvc queue logs NAME`")
    dvc("repro", capture=False)  # restores every member from the run cache, then the report
    remove_experiments(names)
    print("\nMLflow child runs of this params.yaml (all runs of it so far, earlier invocations included):")
    print(timing_table(stage_times(), time.time() - started, args.jobs))


if __name__ == "__main__":
    main()
