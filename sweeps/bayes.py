"""Bayesian (TPE) sweep over the paper's table of RTRRL hyperparameters.

    python sweeps/bayes.py --trials 100                  # on params.yaml's profile, journal under sweeps/results/
    python sweeps/bayes.py --trials 3 --profile smoke --workers 2
    python sweeps/bayes.py --trials 100 --profile capped_shaped --anchor --set env.track_per_seed=true \
        --seeds-per-trial 3
    python sweeps/bayes.py --trials 100 --storage postgresql+psycopg2://user@host/rtrrl --study-name bayes-lru

Search space (paper, Bayesian table): actor lr log-uniform [1e-7, 1e-4], critic lr log-uniform [1e-5, 1e-2],
parameter-change penalty {0, 1e-2, 1e-5}, actor warmup {0, 1000, 3000} steps, and the actor-lr decay
schedule {constant, linear, cosine, exponential}; with --anchor also ours, the behaviour anchor β_π
{0, 0.3, 1, 3, 10} (`finetune.anchor`, not in the paper). The objective is sweeps/objective.py's (--objective).
A trial is pruned when the returns of the laps in which its
actor learns are worse than the best trial's same laps (same seed, same lap, same action noise) with a
one-sided Wilcoxon signed-rank p < 0.1 (`PRUNER`). The median rule pruned on noise here: the laps of trials at
small actor rates differ by a few points, so half of them fell below the median and were stopped after
three laps (2026-12-15, docs/notebook.md: 11 of 14 trials, at lap means of 674–681, the clone's own level).
The first line says the study, the profile and the steps per lap (sweeps/driver.py, `describe_line`). Needs
pretrained checkpoints: without them it stops before any worker starts, naming the files, the `dvc repro`
command that makes them and how long that takes.
"""

from __future__ import annotations

import functools

import optuna

from sweeps import driver, publish
from sweeps.objective import Diverged

#: The search space (the paper's Bayesian table): [low, high] log-uniform, or a list of choices.
SPACE = {
    "actor_lr": {"log_uniform": [1e-7, 1e-4]},
    "critic_lr": {"log_uniform": [1e-5, 1e-2]},
    "penalty": {"choices": [0.0, 1e-2, 1e-5]},
    "warmup_steps": {"choices": [0, 1000, 3000]},
    "decay": {"choices": ["constant", "linear", "cosine", "exponential"]},
}


#: Ours, beyond the paper's table (--anchor).
ANCHOR_SPACE = {"anchor": {"choices": [0.0, 0.3, 1.0, 3.0, 10.0]}}


def space_of(args) -> dict:
    return SPACE | (ANCHOR_SPACE if args.anchor else {})


def suggest(space: dict, trial: optuna.Trial) -> dict:
    return {name: trial.suggest_float(name, *dist["log_uniform"], log=True) if "log_uniform" in dist
            else trial.suggest_categorical(name, dist["choices"]) for name, dist in space.items()}


#: Paired per-lap test against the best trial (`objective.lap_step` pairs the laps); at least 4 laps before it
#: can prune (3 paired differences cannot reach p < 0.1).
PRUNER = optuna.pruners.WilcoxonPruner(p_threshold=0.1)


def open_study(args, seed: int | None = None) -> optuna.Study:
    return optuna.create_study(
        study_name=args.study_name, storage=driver.storage(args.storage, args.study_name), direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=seed), pruner=PRUNER,
        load_if_exists=True,
    )


def worker(args, index: int, n_trials: int):
    driver.worker_setup(index)
    study = open_study(args, seed=args.sampler_seed + index)
    driver.optimize(study, driver.objective_for(args, driver.load(args), functools.partial(suggest, space_of(args))),
                    n_trials, catch=(Diverged,))


def remaining(args, study) -> int:
    return max(args.trials - driver.finished_trials(study), 0)


def main(argv=None):
    parser = driver.parser(__doc__)
    parser.add_argument("--trials", type=int, default=100, help="finished trials the study should have")
    parser.add_argument("--sampler-seed", type=int, default=0)
    parser.add_argument("--anchor", action="store_true", help="also search the behaviour anchor β_π (ours)")
    args = parser.parse_args(argv)
    params = driver.load(args)  # validate before starting anything
    args.study_name = args.study_name or driver.default_study_name("bayes", args, params)
    print(driver.describe_line(args, params), flush=True)
    driver.check_checkpoints(args, params)
    study = open_study(args)
    driver.check_clones(study, driver.clone_digests(args, params))
    driver.describe(study, "bayes", args, space_of(args))
    driver.fail_dead_workers(study, args)  # a study whose sweep was killed
    print(f"study {args.study_name}: {driver.finished_trials(study)} trials finished, {remaining(args, study)} to "
          f"run with {args.workers} worker(s), {len(driver.trial_seeds(args, params))} seed(s) per trial")
    driver.run_workers(worker, args, open_study, functools.partial(remaining, args))
    publish.finish(open_study(args), args)


if __name__ == "__main__":
    driver.run_sweep(main)
