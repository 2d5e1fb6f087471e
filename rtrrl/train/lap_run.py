"""RTRRL fine-tuning of a pretrained policy, lap by lap, with a checkpoint after every lap and resume.

One code path for every task: the caller passes the environment (a lap is an episode), the pretrained
model (actor + optional frozen encoder) and the agent configuration. The run folder holds

    laps.jsonl   one JSON summary per finished lap (return, standard return, TD-error/entropy statistics, …)
    laps.npz     per-lap traces (e.g. the car's x, y, on-road flag), key "lap_NNN"
    state.npz    the agent's flat buffers after the last finished lap, with the lap count, env step count, the
                 lap summaries and, for an environment that can save its state (`env.unwrapped.get_state()`,
                 LineTracking: the car goes on where the lap ended), that state: the commit point of a lap
                 (laps.jsonl is written after it)
    actor.eqx    the fine-tuned model, in the pretraining checkpoint format (evaluate it like any other)

A run that is killed continues from the last finished lap: nothing finished is lost, the unfinished lap
is driven again from its start, and the resumed run is bit-identical to one that was never killed (laps,
evaluations, weights): the agent's buffers hold every random key, optimiser and schedule count and recurrent
state; the environment is put back where the lap ended (its saved state, or the seeded reset of the next lap,
the same reset the uninterrupted run made), and the next lap starts with the action the last step sampled.
A state file that cannot be read is a `CheckpointError` naming it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import equinox as eqx
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from rtrrl.agent import Agent, AgentConfig
from rtrrl.checkpoint import CheckpointError, save_model
from rtrrl.encoded import EncodedNet, encoded
from rtrrl.flat import Buffers
from rtrrl.model import BCModel, ModelSpec
from rtrrl.train.online import OnlineLearner, run_episodes


def _atomic_savez(path: Path, **arrays):
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def find_wrapper(env: gym.Env, cls):
    while env is not None:
        if isinstance(env, cls):
            return env
        env = getattr(env, "env", None)
    return None


class LapCheckpoints:
    """The run folder's files; see the module docstring."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.laps_file, self.state_file = self.folder / "laps.jsonl", self.folder / "state.npz"
        self.traces_file = self.folder / "laps.npz"

    def load(self) -> tuple[list[dict], dict, Buffers | None, int]:
        """(lap summaries, lap traces, buffers, env steps) of the last finished lap; empty for a new run. The
        environment's saved state, if any, is `env_state` afterwards (None: none saved)."""
        self.env_state = None
        if not self.state_file.exists():
            return [], {}, None, 0
        try:
            with np.load(self.state_file) as data:
                laps, env_steps = int(data["laps"]), int(data["env_steps"])
                buffers = Buffers(jnp.asarray(data["real"]), jnp.asarray(data["bits"]))
                committed = json.loads(str(data["summaries"])) if "summaries" in data.files else None
                if "env_state" in data.files:
                    self.env_state = data["env_state"].tobytes()
            if committed is None:  # a run folder from before the summaries were committed with the state
                lines = self.laps_file.read_text().splitlines() if self.laps_file.exists() else []
                committed = [json.loads(line) for line in lines[:laps]]
            traces = {}
            if self.traces_file.exists():
                with np.load(self.traces_file) as data:
                    traces = {k: data[k] for k in data.files if int(k.split("_")[1]) < laps}
        except Exception as err:  # noqa: BLE001 — a damaged run folder: one line naming the file
            raise CheckpointError(f"{self.folder}: its lap checkpoint cannot be read ({type(err).__name__}: {err}); "
                                  "delete the folder to start the run again") from None
        if len(committed) != laps:
            raise CheckpointError(f"{self.laps_file}: {len(committed)} laps logged but {self.state_file} holds {laps}")
        return committed, traces, buffers, env_steps

    def save(self, summaries: list[dict], traces: dict, buffers: Buffers, env_steps: int,
             env_state: bytes | None = None):
        real, bits = (np.asarray(b) for b in buffers)
        if not np.all(np.isfinite(real)):
            raise FloatingPointError(f"refusing to checkpoint a non-finite agent state to {self.state_file}")
        # state.npz is the commit point (it carries the summaries too); laps.jsonl follows it, so a process
        # killed between the writes never shows a lap there that a resumed run would do again
        extra = {} if env_state is None else {"env_state": np.frombuffer(env_state, np.uint8)}
        _atomic_savez(self.traces_file, **traces)
        _atomic_savez(self.state_file, real=real, bits=bits, laps=len(summaries), env_steps=env_steps,
                      summaries=json.dumps(summaries), **extra)
        tmp = self.laps_file.with_name(self.laps_file.name + ".tmp")
        tmp.write_text("".join(json.dumps(s) + "\n" for s in summaries))
        tmp.replace(self.laps_file)


class RunDiverged(FloatingPointError):
    """A lap whose numbers are not a result: it is not committed, and the run stops at its last good lap."""


def divergence(summary: dict) -> str | None:
    """Why a lap's summary shows a diverged run, or None: a non-finite number (the agent had to skip steps on
    non-finite values), or a restore of the last good parameters."""
    bad = [k for k, v in summary.items() if isinstance(v, (float, np.floating)) and not np.isfinite(v)]
    if bad:
        return "non-finite " + ", ".join(bad)
    if summary.get("mean_restored", 0.0) > 0:
        return "the agent restored its last good parameters"
    return None


class LapRun:
    """The bookkeeping of a lap-by-lap run, whatever learns in it: resume from the run folder, restore the
    environment's step counter, and after each lap record the summary and trace, checkpoint, update the bar.
    `summarise_trace(trace)` adds to a lap's summary what its trace says (e.g. speed, time off the road).
    """

    def __init__(self, folder: Path, laps: int, *, env=None, step_counter=None, desc: str = "fine-tune",
                 on_lap: Callable[[dict], None] | None = None, progress: bool = True,
                 summarise_trace: Callable[[np.ndarray], dict] | None = None):
        self.store = LapCheckpoints(folder)
        self.summaries, self.traces, self.buffers, self.env_steps = self.store.load()
        self.env = env
        counter = step_counter(env) if step_counter else None
        if counter is not None:
            counter.total_steps = self.env_steps
        self.laps, self.on_lap, self.summarise_trace = laps, on_lap, summarise_trace
        self.bar = tqdm(total=laps, initial=len(self.summaries), desc=desc, unit="lap", disable=not progress)

    @property
    def remaining(self) -> int:
        return self.laps - len(self.summaries)

    def lap_done(self, summary: dict, trace: list, buffers: Buffers):
        """Record and commit a finished lap; a diverged one raises `RunDiverged` instead (nothing is written)."""
        lap = len(self.summaries)
        why = divergence(summary)
        if why is not None:
            self.bar.close()
            raise RunDiverged(f"lap {lap} diverged ({why}): not recorded; {self.store.folder} keeps its "
                              f"{lap} good laps. Lower the learning rates, or raise the penalty.")
        self.env_steps += summary["steps"]
        if trace and self.summarise_trace is not None:
            summary = {**summary, **self.summarise_trace(np.asarray(trace))}
        self.summaries.append({"lap": lap, **summary, "time": time.time()})  # when the lap ended (epoch seconds)
        if trace:
            self.traces[f"lap_{lap:03d}"] = np.asarray(trace, np.float32)
        self.store.save(self.summaries, self.traces, buffers, self.env_steps, env_state(self.env))
        self.bar.update(1)
        self.bar.set_postfix(lap=lap, ret=f"{summary['return']:.1f}")
        if self.on_lap is not None:
            self.on_lap(self.summaries[-1])

    def finish(self, spec: ModelSpec, model: BCModel, actor, meta: dict) -> list[dict]:
        """Close the bar and write OUT/actor.eqx (the model with the fine-tuned actor, and its encoder if tuned)."""
        self.bar.close()
        meta = {"laps": len(self.summaries), **meta}
        save_model(self.store.folder / "actor.eqx", spec, model_with(model, actor), meta)
        return self.summaries


def env_state(env) -> bytes | None:
    """The environment's state where it can save one (`env.unwrapped.get_state()`), else None."""
    get = getattr(getattr(env, "unwrapped", None), "get_state", None)
    return None if get is None else get()


def resume_env(env, state: bytes | None, seed: int | None):
    """Put `env` where a checkpointed run left it, at the next lap's start; returns that lap's first observation:
    the saved state restored after a reset (`env.unwrapped.set_state`), or the seeded reset of that lap, the
    one the uninterrupted run made (CarRacing)."""
    obs, _ = env.reset(seed=seed)
    if state is not None and hasattr(env.unwrapped, "set_state"):
        obs = env.unwrapped.set_state(state)
    return obs


def model_with(model: BCModel, actor) -> BCModel:
    """`model` with a fine-tuned actor: a `RecurrentNet`, or an `EncodedNet` (the encoder tuned with it)."""
    if isinstance(actor, EncodedNet):
        return eqx.tree_at(lambda m: (m.actor, m.encoder), model, (actor.net, actor.encoder))
    return eqx.tree_at(lambda m: m.actor, model, actor)


def frozen_encoder(model: BCModel):
    """The model's observation → network input map, as a closure (not a bound-method PyTree)."""
    return lambda obs: model.encode(obs)


class LapAlgorithm(Protocol):
    """What learns in a lap-by-lap run: `driver(spec, model, seed, buffers)` gives its `Driver`
    (rtrrl.train.online), fresh or from a checkpoint's buffers, with `buffers` (its state, packed) and
    `actor` (the fine-tuned actor); `stage` names it in the checkpoint and the progress bar."""

    stage: str

    def driver(self, spec: ModelSpec, model: BCModel, seed: int, buffers: Buffers | None): ...


@dataclass(frozen=True)
class RTRRL:
    """RTRRL on the pretrained actor, with a fresh critic; with `tune_encoder` on the pretrained encoder too (the
    actor's and a copy of it in front of the critic: `rtrrl.encoded.EncodedNet`), else behind the frozen one."""

    config: AgentConfig
    stage: str = "finetune"
    tune_encoder: bool = False

    def driver(self, spec: ModelSpec, model: BCModel, seed: int, buffers: Buffers | None) -> OnlineLearner:
        agent = Agent(spec.policy, self.config, spec.input_size, spec.cell, spec.hidden,
                      tuple(sorted(spec.cell_options.items())))
        actor, encode = model.actor, frozen_encoder(model)
        if self.tune_encoder:
            if model.encoder is None:
                raise ValueError("finetune.encoder: tuned needs a model with an encoder (frame observations)")
            actor, encode = encoded(model.encoder, model.actor, spec.obs_shape), (lambda obs: model.prepare(obs))
        state = agent.init(jax.random.PRNGKey(seed), actor=actor)
        compiled = agent.compile(state, encode=encode)
        return OnlineLearner(compiled, compiled.pack(state) if buffers is None else buffers)


def run_laps(
    env: gym.Env,
    spec: ModelSpec,
    model: BCModel,
    algorithm: LapAlgorithm,
    folder: Path,
    *,
    laps: int,
    seed: int = 0,
    lap_track: Callable[[int], int] | None = None,
    summed_info: tuple[str, ...] = (),
    record: Callable | None = None,
    summarise_trace: Callable | None = None,
    step_counter: Callable[[gym.Env], object] | None = None,
    on_lap: Callable[[dict], None] | None = None,
    evaluate_lap: Callable[[object], dict] | None = None,
    progress: bool = True,
) -> list[dict]:
    """Fine-tune `model`'s actor with `algorithm` for `laps` laps (resuming from `folder`); returns all lap
    summaries. Lap k starts from `env.reset(seed=lap_track(k))`; without `lap_track` the first lap (of this
    process) starts from `env.reset(seed=seed)` and every later one goes on (`env.reset()`).

    `step_counter(env)` returns an object with a `total_steps` attribute to restore on resume (the steering
    shift counts steps across laps); `on_lap(summary)` is called after each lap is checkpointed.
    `evaluate_lap(actor)` adds its numbers to each lap's summary (e.g. the mode's returns on the evaluation
    tracks after the lap), before the lap is checkpointed.
    """
    run = LapRun(folder, laps, env=env, step_counter=step_counter, desc=f"{algorithm.stage} {spec.cell}",
                 on_lap=on_lap, progress=progress, summarise_trace=summarise_trace)
    driver = algorithm.driver(spec, model, seed, run.buffers)
    done = len(run.summaries)

    def reset_seed(i: int) -> int | None:  # i: the episode of this process; done + i: the lap
        if lap_track is not None:
            return lap_track(done + i)
        return seed if i == 0 else None

    def lap_done(i, summary, log):
        extra = evaluate_lap(driver.actor) if evaluate_lap is not None else {}
        run.lap_done({**summary, **extra}, log.trace, driver.buffers)

    if run.remaining > 0:
        start = None
        if run.buffers is not None:  # resumed: on from the checkpoint, as if never stopped
            start = driver.resume(resume_env(env, run.store.env_state, reset_seed(0)))
        run_episodes(env, driver, reset_seed, episodes=run.remaining,
                     summed_info=summed_info, record=record, on_episode=lap_done, start=start)
    return run.finish(spec, model, driver.actor, {"stage": algorithm.stage, "seed": seed})


def rtrrl_finetune(env: gym.Env, spec: ModelSpec, model: BCModel, config: AgentConfig, folder: Path,
                   **laps) -> list[dict]:
    """RTRRL lap by lap: `run_laps` with `RTRRL(config)`."""
    return run_laps(env, spec, model, RTRRL(config), folder, **laps)
