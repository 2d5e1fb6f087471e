"""The pipeline's stages as functions of the typed params (rtrrl.config): `run_<stage>(params, task, cell, seed)`
writes the stage's files and returns its results (docs/design.md § Configuration, § Outputs).

experiments/stage.py (what `dvc repro` runs), the experiment commands and the sweeps call these. A file
argument left at None is the pipeline's path (`Task.outputs`) for the stage's main output; an optional side
output (a history, a summary, trajectories, an MCAP log) is written only when given.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from rtrrl.checkpoint import load_model, save_model, weights_digest
from rtrrl.config import ModelConfig, Params, params_to_dict
from rtrrl.envs.wrappers import SteeringShift
from rtrrl.model import ModelSpec
from rtrrl.tasks import Task
from rtrrl.train.bc import BCConfig, DemosTooShort, train_bc
from rtrrl.train.closed_loop import closed_loop_score, evaluate
from rtrrl.train.lap_run import RTRRL, LapCheckpoints, find_wrapper, model_with, run_laps
from rtrrl.train.ppo import PPOConfig, PPOLaps

#: The fine-tuning stages whose steering is shifted after N_s steps (shift_sun: LineTracking's sun too).
SHIFTED = ("shift", "shift_sun")
#: The evaluated model → the fine-tuning stage that made it (None: the pretrained checkpoint).
EVALUATED = {"pretrained": None, "finetuned": "finetune", "ppo": "ppo"}


def write_json(path: Path, data) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))


def run_record(params: Params, stage: str, cell: str, seed, checkpoint) -> dict:
    """What an MCAP log's metadata says about the run."""
    return {"stage": stage, "cell": cell, "seed": seed, "checkpoint": str(checkpoint),
            "params": json.dumps(params_to_dict(params))}


# -- demos -------------------------------------------------------------------------------------------------
def run_demos(params: Params, task: Task, *, out: Path | None = None, **recording) -> dict:
    """Record the task's demonstrations into `out` (+ summary.json); `recording`: CarRacing's `human`, `first_track`."""
    out = Path(out or task.outputs.demos)
    rows = task.record_demos(params, out, **recording)
    write_json(out / "summary.json", rows)
    return {"episodes": rows}


# -- pretrain ----------------------------------------------------------------------------------------------
def model_spec(model: ModelConfig, task: Task, cell: str, obs_shape) -> ModelSpec:
    options = {"rule": model.ctrnn_rule} if cell == "ctrnn" else {}
    return ModelSpec(cell, model.hidden, task.action_scale, tuple(obs_shape), latent=model.latent,
                     cell_options=options, obs_max=task.obs_max)


def bc_config(params: Params, task: Task) -> BCConfig:
    t = params.pretrain
    return BCConfig(epochs=t.epochs, lr=t.lr, seq_len=t.seq_len, batch_size=t.batch_size,
                    val_fraction=t.val_fraction, rec_weight=t.rec_weight,
                    keep_best=t.keep_best, select_from=t.select_from, select_every=t.select_every, shift=t.shift,
                    carry_state=t.carry_state, censor_low=task.censor_low(t.censor))


def selection_score(params: Params, task: Task, spec: ModelSpec):
    """(score, env to close) of the closed-loop model selection (the mode's mean return on the task's selection
    episodes, never its evaluation's); (None, None) unless `pretrain.keep_best` by `driving`."""
    if not (params.pretrain.keep_best and params.pretrain.select_by == "driving"):
        return None, None
    env, seeds = task.selection(params)
    return closed_loop_score(env, spec.policy, seeds), env


def run_pretrain(params: Params, task: Task, cell: str, seed: int, *, demos: Path | None = None,
                 out: Path | None = None, history: Path | None = None) -> dict:
    """Behaviour cloning of (cell, seed) on the task's demonstrations; writes the checkpoint `out` (and the
    per-epoch `history`); returns {"checkpoint", "history"}. Raises `DemoFormatError`, `DemosTooShort`."""
    demos, out = Path(demos or task.outputs.demos), Path(out or task.outputs.checkpoint(cell, seed))
    episodes = task.load_demos(demos)
    spec = model_spec(params.model, task, cell, episodes[0][0].shape[1:])
    config = bc_config(params, task)
    key_model, key_train = jax.random.split(jax.random.PRNGKey(seed))
    bar = tqdm(total=config.epochs, desc=f"pretrain {cell} seed {seed}", unit="epoch")

    def on_epoch(epoch, row):
        bar.update(1)
        bar.set_postfix(train=f"{row['train_loss']:.3f}", val=f"{row.get('val_loss', float('nan')):.3f}")

    score, env = selection_score(params, task, spec)
    try:
        model, rows = train_bc(spec.build(key_model), spec.policy, episodes, config, key=key_train,
                               on_epoch=on_epoch, score=score)
    except DemosTooShort:
        bar.leave = False  # the bar leaves no line: the caller's message is the only one
        bar.clear()
        raise
    finally:
        bar.close()
        if env is not None:
            env.close()
    meta = {"stage": "pretrain", "seed": seed, "demos": str(demos), "history": rows, "bc": config.__dict__}
    save_model(out, spec, model, meta)
    if history is not None:
        write_json(history, rows)
    return {"checkpoint": str(out), "history": rows}


# -- evaluate ----------------------------------------------------------------------------------------------
def evaluated_checkpoint(task: Task, model: str, cell: str, seed: int) -> Path:
    stage = EVALUATED[model]
    return task.outputs.checkpoint(cell, seed) if stage is None else task.outputs.run(stage, cell, seed) / "actor.eqx"


def episode_row(task: Task, result: dict) -> dict:
    """One evaluation episode's row: what every task reports, then the task's own columns."""
    info = result["info"]
    return {"seed": result["seed"], "return": result["return"], "steps": result["steps"],
            "lap_finished": bool(info.get("lap_finished", 0.0)), "sigma": result["sigma"],
            **task.summarise_trace(result["trace"]), **task.episode_row(result)}


def run_evaluate(params: Params, task: Task, cell: str | None, seed: int, *, model: str = "pretrained",
                 checkpoint: Path | None = None, out: Path | None = None, trajectories: Path | None = None,
                 log: Path | None = None, sample_seed: int | None = None,
                 shift: tuple[float, int] | None = None) -> dict:
    """Closed-loop evaluation of the `model` of (cell, seed) (or of `checkpoint`) on the task's evaluation
    episodes, with the mode action, or with `sample_seed` sampled actions of fine-tuning's behaviour policy (σ ≤
    `finetune.sigma_max`), under the steering `shift` (δ_s, N_s) if given; writes the summary `out` (and the
    per-step `trajectories`, the MCAP `log`); returns the summary."""
    checkpoint = Path(checkpoint or evaluated_checkpoint(task, model, cell, seed))
    out = Path(out or task.outputs.metrics(f"eval_{model}", cell, seed))
    spec, net, meta = load_model(checkpoint, expect=None if cell is None else {"cell": cell})
    env = task.make_env(params, shift=shift, log=log, run=run_record(params, "evaluate", spec.cell, seed, checkpoint))
    policy = spec.policy if sample_seed is None else spec.policy.capped(params.finetune.sigma_max)
    results = []
    try:
        for i, reset_seed in enumerate(tqdm(task.eval_seeds(params, seed), desc="evaluate", unit="episode")):
            key = None if sample_seed is None else jax.random.fold_in(jax.random.PRNGKey(sample_seed), i)
            (r,) = evaluate(env, net.actor, policy, [reset_seed], encode=net.encode, record=task.record,
                            sample_key=key)
            results.append(r)
    finally:
        env.close()
    rows = [episode_row(task, r) for r in results]
    summary = {"checkpoint": str(checkpoint), "cell": spec.cell, "stage": meta.get("stage"), "task": task.name,
               "actions": "mode" if sample_seed is None else f"sampled (seed {sample_seed}, σ ≤ {policy.sigma_max})",
               "episodes": rows, "median_return": float(np.median([r["return"] for r in rows])),
               "total_return": float(np.sum([r["return"] for r in rows])), **task.eval_totals(rows)}
    write_json(out, summary)
    if trajectories is not None:
        Path(trajectories).parent.mkdir(parents=True, exist_ok=True)
        np.savez(trajectories, **{f"episode_{i}": np.asarray(r["trace"], np.float32) for i, r in enumerate(results)})
    return summary


# -- finetune, shift, shift_sun, ppo -----------------------------------------------------------------------
def first_learning_lap(params: Params) -> int:
    """The first fine-tuning lap in which the actor's rate is not 0 (`finetune.delay_steps` holds it at 0)."""
    return -(-params.finetune.delay_steps // params.env.lap_steps)


def log_path(out: Path) -> Path:
    """OUT/log.mcap for a new run, OUT/log.from-lap-NNN.mcap when resuming after NNN finished laps."""
    done = len(LapCheckpoints(out).load()[0])
    return out / ("log.mcap" if done == 0 else f"log.from-lap-{done:03d}.mcap")


def lap_evaluation(params: Params, task: Task, spec: ModelSpec, model, seed: int, env) -> Callable[[object], dict]:
    """evaluate(actor) = {"eval_returns": the mode's return per evaluation episode, "eval_median_return", and
    per episode the task's columns of `run_evaluate`'s rows, "eval_<column>" (CarRacing: the standard return, the
    mean centreline distance and speed)}: the task's evaluation of an actor in the middle of fine-tuning."""

    def evaluate_actor(actor) -> dict:
        tuned = model_with(model, actor)  # with its encoder, if fine-tuning tunes it
        results = evaluate(env, tuned.actor, spec.policy, task.eval_seeds(params, seed), encode=tuned.encode,
                           record=task.record)
        rows = [episode_row(task, r) for r in results]
        returns = [r["return"] for r in rows]
        columns = [k for k in rows[0] if k not in ("seed", "return", "steps", "lap_finished", "sigma")]
        return {"eval_returns": returns, "eval_median_return": float(np.median(returns)),
                **{f"eval_{k}": [r[k] for r in rows] for k in columns}}

    return evaluate_actor


def recipe(params: Params, task: Task, checkpoint: Path, noise_seed: int) -> dict:
    """What fine-tuning's laps before a steering shift depend on: the checkpoint's weights, the noise seed, the
    task and every params section but the shift's settings (RUN/recipe.json, compared by `continue_unshifted`)."""
    sections = params_to_dict(params)
    for key in ("shift_laps", "shift_delta", "shift_after"):
        section, name = task.keys[key].split(".")
        sections[section] = {k: v for k, v in sections[section].items() if k != name}
    return {"checkpoint": weights_digest(checkpoint), "noise_seed": noise_seed, "task": task.name, "params": sections}


def continue_unshifted(unshifted: Path, out: Path, *, shift_after: int, laps: int, summed_info=()) -> int:
    """Start the shifted run folder `out` at the last lap of `unshifted`, an un-shifted fine-tuning with the same
    recipe (RUN/recipe.json), where all of that run's steps come before the shift (at total step `shift_after`)
    and `out` has no lap yet: those laps are the shifted run's first ones, bit for bit (tests/test_resume.py), so
    they are copied, not driven again. Their per-lap evaluations (`eval_*`) are left out, and what only the
    shifted environment reports (`summed_info`: the shift's flag) is 0 in them, as the shifted run's own laps
    before the shift would say. Returns the laps copied (0: nothing done)."""
    target, source = LapCheckpoints(out), LapCheckpoints(unshifted)
    same = [(folder / "recipe.json").read_text() if (folder / "recipe.json").exists() else None
            for folder in (unshifted, out)]
    if target.state_file.exists() or not source.state_file.exists() or None in same or same[0] != same[1]:
        return 0
    summaries, traces, buffers, env_steps = source.load()
    if env_steps > shift_after or len(summaries) > laps:
        return 0
    kept = [{**{k: 0.0 for k in summed_info}, **{k: v for k, v in row.items() if not k.startswith("eval_")}}
            for row in summaries]
    target.save(kept, traces, buffers, env_steps, source.env_state)
    return len(kept)


def lap_algorithm(params: Params, task: Task, stage: str):
    """What learns in the lap stage `stage`: the PPO baseline at "ppo", else RTRRL (the task's optimiser setting)."""
    finetune = dataclasses.replace(params.finetune, adam=task.setting(params, "adam"))
    if stage == "ppo":
        return PPOLaps(PPOConfig.of(finetune, params.ppo))
    return RTRRL(finetune.agent_config(), tune_encoder=finetune.encoder == "tuned")


def run_finetune(params: Params, task: Task, cell: str | None, seed: int, *, stage: str = "finetune",
                 checkpoint: Path | None = None, out: Path | None = None, summary: Path | None = None,
                 on_lap: Callable[[dict], None] | None = None, progress: bool = True,
                 noise_seed: int | None = None, continues: Path | None = None) -> dict:
    """Fine-tune the pretrained (cell, seed) (or `checkpoint`) lap by lap into the run folder `out` (resumable):
    RTRRL, with the steering shift at the `SHIFTED` stages, or the PPO baseline at stage "ppo". Where the task
    evaluates every lap (CarRacing's `env.eval_every_lap`), RTRRL's un-shifted stage adds the mode's evaluation
    after each lap to its summary (`lap_evaluation`: the paper's per-lap line plot; PPO's only evaluation is the one
    after its laps, as in the paper's PPO table). Writes the lap summaries to `summary` too; returns
    {"laps", "final_return"}. `noise_seed` (default `seed`) seeds the critic's initialisation and the action
    noise; the fine-tuning track stays `seed`'s, so two noise seeds are replicates of one recipe on one clone.
    A shifted stage given the folder of the un-shifted run it `continues` starts where that run ended if it ended
    before the shift (`continue_unshifted`)."""
    checkpoint = Path(checkpoint or task.outputs.checkpoint(cell, seed))
    out = Path(out or task.outputs.run(stage, cell, seed))
    spec, model, _ = load_model(checkpoint, expect=None if cell is None else {"cell": cell})
    shifted = stage in SHIFTED
    laps = task.setting(params, "shift_laps" if shifted else "laps")
    shift = (task.setting(params, "shift_delta"), task.setting(params, "shift_after")) if shifted else None
    noise_seed = seed if noise_seed is None else noise_seed
    write_json(out / "recipe.json", recipe(params, task, checkpoint, noise_seed))
    if shifted and continues is not None:
        copied = continue_unshifted(Path(continues), out, shift_after=shift[1], laps=laps, summed_info=task.summed_info)
        if copied and progress:
            print(f"{stage}: its first {copied} laps are those of {continues} (before the shift)")
    algorithm = lap_algorithm(params, task, stage)
    log = log_path(out) if task.logs_mcap else None
    env = task.make_env(params, shift=shift, sun=stage == "shift_sun", log=log,
                        run=run_record(params, stage, spec.cell, seed, checkpoint), learner=True)
    eval_env = task.make_env(params) if task.evaluates_every_lap(params) and stage == "finetune" else None
    try:
        lap_rows = run_laps(
            env, spec, model, algorithm, out, laps=laps, seed=noise_seed,
            lap_track=task.finetune_track(params, seed),
            summed_info=task.summed_info, record=task.record, summarise_trace=task.summarise_trace,
            step_counter=lambda e: find_wrapper(e, SteeringShift), on_lap=on_lap, progress=progress,
            evaluate_lap=None if eval_env is None else lap_evaluation(params, task, spec, model, seed, eval_env),
        )
    finally:
        env.close()
        if eval_env is not None:
            eval_env.close()
    result = {"laps": lap_rows, "final_return": lap_rows[-1]["return"]}
    if summary is not None:
        write_json(summary, result)
    return result
