"""The sweep objective: fine-tune pretrained CarRacing policies with a trial's hyperparameters, then evaluate.

value (`OBJECTIVES`), over all evaluation episodes (tracks) of the trial's `seeds_per_trial` seeds, each
fine-tuned `draws` times with other action noise and critic initialisation (noise seed s + 100·d, d < draws: the
draws of `experiments/studies/finetune_study.py --noise-seed-offset 100·d`, the same in every trial, so that trials are
compared on shared draws and one lucky draw does not pick the best trial):
- "paired" (the default): the median over episodes of after − before, the same clone on the same track
  (`rtrrl.comparison.paired_change`). The clones of one cell differ by hundreds on a track, so the median of the
  returns after mostly says which clone sits in the middle; the paired change says what fine-tuning did to each.
  The clone's evaluation ("before") is deterministic (the mode): it runs once per study and seed and is kept in
  the study's user attribute `before.seedS`.
- "median": the median evaluation return after fine-tuning: the statistic the paper reports (5 seeds × 3
  tracks), robust to one seed's crash (the mean of per-seed medians moved by ≈ 500 when one seed crashed on two
  tracks). The studies published before 2026-12-21 used it.
Each episode's return after is kept, per seed (key "s", or "s.drawd" for draw d > 0), in the trial's user
attribute `eval_returns` and in MLflow. Each lap writes
its MLflow metric at once, so a killed trial's run keeps the laps it finished. Each lap in which the actor
learns (from `first_learning_lap` on) reports its return as an intermediate value for pruning, at step
`lap_step(seed, lap, draw)`: the (seed, draw, lap) is an instance with the same clone and action noise in every
trial, so a pruner can compare trials lap by lap (paired; `sweeps/bayes.py`). The laps before it are the
clone's, the same in every trial, so pruning on them is pruning on noise. A run that diverges (non-finite returns, or
the agent's non-finite guard had to skip or restore) raises `Diverged`: the trial FAILS and the study goes on; ±inf is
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

from rtrrl.comparison import paired_change
from rtrrl.config import Params, flatten
from rtrrl.stages import first_learning_lap, run_evaluate, run_finetune
from rtrrl.tasks import DEFAULT_TASK, TASKS
from rtrrl.tracking import child_run


class Diverged(RuntimeError):
    """A fine-tuning run whose numbers are not a result."""


#: The objectives a study can maximise (see the module's docstring).
OBJECTIVES = ("paired", "median")


#: The task the sweeps tune (CarRacing).
SWEPT_TASK = DEFAULT_TASK


def checkpoint_path(folder: Path, cell: str, seed: int) -> Path:
    """The checkpoint of (cell, seed) in `folder`, named as the pipeline's pretrain stage names it."""
    return Path(folder) / TASKS[SWEPT_TASK].outputs.checkpoint(cell, seed).name


def with_finetune(params: Params, values: dict) -> Params:
    return dataclasses.replace(params, finetune=dataclasses.replace(params.finetune, **values))


#: The noise seed of draw d of seed s is s + NOISE_DRAW_OFFSET·d (finetune_study's replicates use the same).
NOISE_DRAW_OFFSET = 100
#: Draws per seed at most (draw d's laps take Optuna steps 1000·s + 100·d + lap).
MAX_DRAWS = 10


def lap_step(seed: int, lap: int, draw: int = 0) -> int:
    """The Optuna step of (seed, draw, lap): one instance id per lap of each seed's draw, the same in every trial."""
    if not (0 <= draw < MAX_DRAWS and 0 <= lap < 100):
        raise ValueError(f"lap_step needs draw < {MAX_DRAWS} and lap < 100, got draw {draw}, lap {lap}")
    return 1000 * seed + 100 * draw + lap


def draw_key(seed: int, draw: int) -> str:
    """The key of (seed, draw) in `eval_returns` and MLflow's metric names: "s" for draw 0 (as in studies without
    draws), else "s.drawd"."""
    return str(seed) if draw == 0 else f"{seed}.draw{draw}"


def report_lap(trial: optuna.Trial, mlrun, seed: int, lap: dict, first_lap: int = 0, draw: int = 0):
    """`run_finetune`'s `on_lap`: the lap's return to MLflow (written now); from lap `first_lap` on, also to
    Optuna at step `lap_step(seed, lap, draw)`, then ask the pruner."""
    if not math.isfinite(lap["return"]) or lap["mean_skipped"] > 0 or lap["mean_restored"] > 0:
        raise Diverged(f"trial {trial.number}: non-finite updates in lap {lap['lap']}")
    mlrun.log_metrics({f"seed{draw_key(seed, draw)}.lap_return": lap["return"]}, step=lap["lap"])  # stamped as it ends
    mlrun.flush()
    if lap["lap"] < first_lap:
        return
    trial.report(float(lap["return"]), step=lap_step(seed, lap["lap"], draw))
    if trial.should_prune():
        raise optuna.TrialPruned()


def evaluation_returns(params: Params, cell: str, seed: int, checkpoint: Path) -> list[float]:
    """The return of each evaluation episode of `checkpoint` (the mode, on `env.eval_tracks`)."""
    with tempfile.TemporaryDirectory() as folder:
        evaluation = run_evaluate(params, TASKS[SWEPT_TASK], cell, seed, checkpoint=checkpoint,
                                  out=Path(folder) / "evaluation.json")
    return [e["return"] for e in evaluation["episodes"]]


def clone_returns(study: optuna.Study, params: Params, cell: str, seed: int, checkpoints: Path) -> list[float]:
    """The clone's evaluation returns ("before"), evaluated once per study and seed (`before.seedS`)."""
    key = f"before.seed{seed}"
    if key not in study.user_attrs:
        study.set_user_attr(key, evaluation_returns(params, cell, seed, checkpoint_path(checkpoints, cell, seed)))
    return study.user_attrs[key]


def objective_value(objective: str, after: dict[str, list[float]], before: dict[str, list[float]] | None) -> float:
    """`objective` ("paired" or "median") of the returns after, per `draw_key` (and before, per seed, for
    "paired": every draw of a seed is paired with that seed's clone)."""
    if objective == "median":
        return float(np.median([r for rs in after.values() for r in rs]))
    keys = sorted(after)
    seed_of = lambda key: key.split(".")[0]
    return paired_change([r for k in keys for r in before[seed_of(k)]], [r for k in keys for r in after[k]])[0]


def run_trial(trial: optuna.Trial, params: Params, values: dict, *, cell: str, seeds: list[int], checkpoints: Path,
              group: str, objective: str = "paired", draws: int = 1) -> float:
    p = with_finetune(params, values)
    p = dataclasses.replace(p, env=dataclasses.replace(p.env, eval_every_lap=False))  # judged once, after its laps
    before = ({str(seed): clone_returns(trial.study, params, cell, seed, checkpoints) for seed in seeds}
              if objective == "paired" else None)
    returns: dict[str, list[float]] = {}
    with child_run(f"sweep:{trial.study.study_name}", group, f"trial-{trial.number}", flatten({"finetune": values}),
                   {"cell": cell, "trial": trial.number}) as mlrun:
        for seed in seeds:
            for draw in range(draws):
                key = draw_key(seed, draw)
                on_lap = functools.partial(report_lap, trial, mlrun, seed, first_lap=first_learning_lap(p), draw=draw)
                with tempfile.TemporaryDirectory() as folder:
                    try:
                        run_finetune(p, TASKS[SWEPT_TASK], cell, seed,
                                     checkpoint=checkpoint_path(checkpoints, cell, seed),
                                     out=Path(folder), on_lap=on_lap, progress=False,
                                     noise_seed=seed + NOISE_DRAW_OFFSET * draw)
                    except FloatingPointError as err:  # a non-finite state is never checkpointed
                        raise Diverged(f"trial {trial.number}, seed {key}: {err}") from err
                    returns[key] = evaluation_returns(p, cell, seed, Path(folder) / "actor.eqx")
                for track, ret in enumerate(returns[key]):
                    mlrun.log_metrics({f"seed{key}.eval_return": ret}, step=track)
                trial.set_user_attr("eval_returns", returns)
        value = objective_value(objective, returns, before)
        if not math.isfinite(value):
            raise Diverged(f"trial {trial.number}: objective {value}")
        mlrun.log_metrics({"objective": value})
    return value
