"""Grid sweep over the paper's grid table of RTRRL hyperparameters.

    python sweeps/grid.py                     # one factor at a time around params.yaml's values
    python sweeps/grid.py --full              # the full product (4·3·3·4·4 = 576 points)
    python sweeps/grid.py --profile smoke --workers 2

Grid (paper): actor lr {1e-3, 1e-4, 1e-5, 1e-6}, critic lr {1e-3, 1e-4, 1e-5}, entropy {0, 1e-3, 1e-4},
penalty {0, 1e-2, 1e-4, 1e-5}, actor warmup {0, 1000, 3000, 10000}. Every point is one trial, measured to
the end (no pruning); a point whose trial failed is queued again when the study is resumed. The first line says
the study, the profile and the steps per lap. Needs pretrained checkpoints: without them it stops before any worker
starts, naming the files, the `dvc repro` command that makes them and how long that takes.
"""

from __future__ import annotations

import functools
import itertools

import optuna
from optuna.trial import TrialState

from sweeps import driver, publish
from sweeps.objective import Diverged

DONE = (TrialState.COMPLETE, TrialState.PRUNED)
PENDING = (TrialState.WAITING, TrialState.RUNNING)

GRID = {
    "actor_lr": [1e-3, 1e-4, 1e-5, 1e-6],
    "critic_lr": [1e-3, 1e-4, 1e-5],
    "entropy": [0.0, 1e-3, 1e-4],
    "penalty": [0.0, 1e-2, 1e-4, 1e-5],
    "warmup_steps": [0, 1000, 3000, 10000],
}


def grid_with(baseline: dict) -> dict:
    """GRID with the baseline's value of each factor added where the paper's grid lacks it (e.g. a profile's
    actor lr 3e-6), so the one-factor-at-a-time points around the baseline are points of the grid."""
    return {name: sorted(set(values) | {baseline[name]}, reverse=name != "warmup_steps")
            for name, values in GRID.items()}


def points(grid: dict, baseline: dict, full: bool) -> list[dict]:
    """The grid's points: the full product, or the baseline with one factor changed at a time."""
    if full:
        return [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    out = [dict(baseline)]
    for name, values in grid.items():
        out += [{**baseline, name: v} for v in values if v != baseline[name]]
    return out


def suggest(trial: optuna.Trial, grid: dict) -> dict:
    return {name: trial.suggest_categorical(name, values) for name, values in grid.items()}


def baseline_of(params) -> dict:
    return {name: getattr(params.finetune, name) for name in GRID}


def open_study(args) -> optuna.Study:
    return optuna.create_study(study_name=args.study_name, storage=driver.storage(args.storage, args.study_name),
                               direction="maximize", pruner=optuna.pruners.NopPruner(), load_if_exists=True)


def is_grid_point(trial: optuna.Trial) -> bool:
    """Whether a trial that `ask` handed out is a queued grid point (else Optuna made up a fresh one)."""
    return "fixed_params" in trial.study.get_trials(deepcopy=False)[trial.number].system_attrs


def worker(args, index: int, n_trials: int):
    driver.worker_setup(index)
    params = driver.load(args)
    grid = grid_with(baseline_of(params))
    point = driver.objective_for(args, params, functools.partial(suggest, grid=grid))

    def objective(trial):
        if not is_grid_point(trial):  # the queue ran dry (another worker took the last points)
            trial.study.stop()
            raise optuna.TrialPruned("no grid point left in the queue")
        return point(trial)

    driver.optimize(open_study(args), objective, n_trials, catch=(Diverged,))


def waiting(study) -> int:
    return len(study.get_trials(deepcopy=False, states=(TrialState.WAITING,)))


def point_key(point: dict) -> tuple:
    return tuple(sorted(point.items()))


def trial_point(trial) -> tuple:
    """A trial's grid point (`point_key`): its params, or an enqueued trial's fixed params (it has no params yet)."""
    return point_key({**trial.system_attrs.get("fixed_params", {}), **trial.params})


def enqueue_todo(study, wanted: list[dict]) -> int:
    """Enqueue each point of `wanted` that no trial holds done (complete, pruned) or pending (waiting, running),
    so a failed point is queued again (GridSampler never retries one); the number of points done."""
    trials = study.get_trials(deepcopy=False)
    done = {trial_point(t) for t in trials if t.state in DONE}
    held = done | {trial_point(t) for t in trials if t.state in PENDING}
    for point in wanted:
        if point_key(point) not in held:
            study.enqueue_trial(point)
            held.add(point_key(point))
    return len(done)


def main(argv=None):
    parser = driver.parser(__doc__)
    parser.add_argument("--full", action="store_true", help="the full product instead of one factor at a time")
    args = parser.parse_args(argv)
    params = driver.load(args)
    args.study_name = args.study_name or driver.default_study_name(f"grid-{'full' if args.full else 'ofat'}", args,
                                                                   params)
    print(driver.describe_line(args, params), flush=True)
    driver.check_checkpoints(args, params)
    study = open_study(args)
    baseline = baseline_of(params)
    driver.check_clones(study, driver.clone_digests(args, params))
    driver.describe(study, "grid", args, {name: {"choices": values} for name, values in grid_with(baseline).items()}
                    | {"baseline": baseline, "full": args.full})
    driver.fail_dead_workers(study, args)  # a study whose sweep was killed: its points are queued again
    done = enqueue_todo(study, points(grid_with(baseline), baseline, args.full))
    print(f"study {args.study_name}: {done} points done, {waiting(study)} queued, {args.workers} worker(s)")
    driver.run_workers(worker, args, open_study, waiting)
    publish.finish(open_study(args), args)


if __name__ == "__main__":
    driver.run_sweep(main)
