"""The sweep objective: fine-tune pretrained CarRacing policies with a trial's hyperparameters, then evaluate.

value = the median evaluation return after fine-tuning over all evaluation episodes (tracks) of the trial's
`seeds_per_trial` seeds: the statistic the paper reports (5 seeds × 3 tracks), robust to one seed's crash
(the mean of per-seed medians moved by ≈ 500 when one seed crashed on two tracks). Each episode's return is
kept, per seed, in the trial's user attribute `eval_returns` and in MLflow. Each lap writes
its MLflow metric at once, so a killed trial's run keeps the laps it finished. Each lap in which the actor
learns (from `first_learning_lap` on) reports its return as an intermediate value for pruning, at step
`lap_step(seed, lap)`: the (seed, lap) is an instance with the same clone and the same action noise in every
trial, so a pruner can compare trials lap by lap (paired; `sweeps/bayes.py`). The laps before it are the
clone's, the same in every trial, so pruning on them is pruning on noise. A run that diverges (non-finite returns, or the agent's
non-finite guard had to skip or restore) raises `Diverged`: the trial FAILS and the study goes on; ±inf is
never returned as a result.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tempfile
from pathlib import Path

import numpy as np
import optuna

from rtrrl.config import Params, flatten
from rtrrl.stages import run_evaluate, run_finetune
from rtrrl.tasks import DEFAULT_TASK, TASKS
from rtrrl.tracking import child_run


class Diverged(RuntimeError):
    """A fine-tuning run whose numbers are not a result."""


#: The task the sweeps tune (CarRacing).
SWEPT_TASK = DEFAULT_TASK


def checkpoint_path(folder: Path, cell: str, seed: int) -> Path:
    """The checkpoint of (cell, seed) in `folder`, named as the pipeline's pretrain stage names it."""
    return Path(folder) / TASKS[SWEPT_TASK].outputs.checkpoint(cell, seed).name


def with_finetune(params: Params, values: dict) -> Params:
    return dataclasses.replace(params, finetune=dataclasses.replace(params.finetune, **values))


def first_learning_lap(params: Params) -> int:
    """The first lap in which the actor's rate is not 0 (`finetune.delay_steps` holds it at 0)."""
    return -(-params.finetune.delay_steps // params.env.lap_steps)


def lap_step(seed: int, lap: int) -> int:
    """The Optuna step of (seed, lap): one instance id per lap of each seed, the same in every trial."""
    return 1000 * seed + lap


def report_lap(trial: optuna.Trial, mlrun, seed: int, lap: dict, first_lap: int = 0):
    """`run_finetune`'s `on_lap`: the lap's return to MLflow (written now); from lap `first_lap` on, also to
    Optuna at step `lap_step(seed, lap)`, then ask the pruner."""
    if not math.isfinite(lap["return"]) or lap["mean_skipped"] > 0 or lap["mean_restored"] > 0:
        raise Diverged(f"trial {trial.number}: non-finite updates in lap {lap['lap']}")
    mlrun.log_metrics({f"seed{seed}.lap_return": lap["return"]}, step=lap["lap"])  # stamped as it ends
    mlrun.flush()
    if lap["lap"] < first_lap:
        return
    trial.report(float(lap["return"]), step=lap_step(seed, lap["lap"]))
    if trial.should_prune():
        raise optuna.TrialPruned()


def run_trial(trial: optuna.Trial, params: Params, values: dict, *, cell: str, seeds: list[int], checkpoints: Path,
              group: str) -> float:
    p, task = with_finetune(params, values), TASKS[SWEPT_TASK]
    p = dataclasses.replace(p, env=dataclasses.replace(p.env, eval_every_lap=False))  # judged once, after its laps
    returns: dict[str, list[float]] = {}
    with child_run(f"sweep:{trial.study.study_name}", group, f"trial-{trial.number}", flatten({"finetune": values}),
                   {"cell": cell, "trial": trial.number}) as mlrun:
        for seed in seeds:
            on_lap = functools.partial(report_lap, trial, mlrun, seed, first_lap=first_learning_lap(p))
            with tempfile.TemporaryDirectory() as folder:
                try:
                    run_finetune(p, task, cell, seed, checkpoint=checkpoint_path(checkpoints, cell, seed),
                                 out=Path(folder), on_lap=on_lap, progress=False)
                except FloatingPointError as err:  # a non-finite state is never checkpointed
                    raise Diverged(f"trial {trial.number}, seed {seed}: {err}") from err
                evaluation = run_evaluate(p, task, cell, seed, checkpoint=Path(folder) / "actor.eqx",
                                          out=Path(folder) / "evaluation.json")
            returns[str(seed)] = [e["return"] for e in evaluation["episodes"]]
            for track, ret in enumerate(returns[str(seed)]):
                mlrun.log_metrics({f"seed{seed}.eval_return": ret}, step=track)
            trial.set_user_attr("eval_returns", returns)
        value = float(np.median([r for rs in returns.values() for r in rs]))
        if not math.isfinite(value):
            raise Diverged(f"trial {trial.number}: objective {value}")
        mlrun.log_metrics({"objective": value})
    return value
