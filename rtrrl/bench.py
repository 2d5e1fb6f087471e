"""Latency benchmarks, written as JSON (not timed tests).

    python -m rtrrl.bench cells [--hidden 32 64 128] [--input 32] [--calls 2000] [--out FILE]
    python -m rtrrl.bench agent [--hidden 32 64 128] [--vmapped 5]
    python -m rtrrl.bench linetracking [--hidden 64] [--steps 3000]
    python -m rtrrl.bench carracing [--tracks 0 1 2] [--steps 1000] [--laps 10] [--checkpoint MODEL.eqx]
    python -m rtrrl.bench bc [--batch 2 4 8 16 32] [--cells lrcssm] [--tasks carracing linetracking]

Every measured function is jitted and takes and returns one flat buffer (see `rtrrl.flat`), as the
fine-tuning loop does; the numbers are wall-clock latencies of single calls including dispatch. `carracing`
times the environments alone (no JAX): gymnasium's CarRacing-v3 against `rtrrl.envs.fast_carracing`; then
the end-to-end RTRRL fine-tuning run (`rtrrl.train.lap_run.rtrrl_finetune`, `--laps` laps) on each of the two.
`bc` times behaviour cloning's epochs (`rtrrl.train.bc.train_bc`, the pretraining defaults) against the batch size.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from rtrrl.agent import Agent, AgentConfig
from rtrrl.cells import make_cell
from rtrrl.flat import Buffers, Flattener
from rtrrl.runtime import pin_to_one_core

DEFAULT_OUT = Path("reports/benchmarks")

#: Benchmarked cell variants: name -> (cell type, constructor options).
CELL_VARIANTS = {
    "ctrnn-rflo": ("ctrnn", {"rule": "rflo"}),
    "ctrnn-rtrl": ("ctrnn", {"rule": "rtrl"}),
    "lru": ("lru", {}),
    "lrcssm": ("lrcssm", {}),
}


def latency(step: Callable, carry, *args, calls: int = 2000, warmup: int = 50) -> dict:
    """Median and p99 wall time (ms) of `carry = step(carry, *args)`, each call waited for."""
    for _ in range(warmup):
        carry = step(carry, *args)
    jax.block_until_ready(carry)
    times = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        carry = jax.block_until_ready(step(carry, *args))
        times[i] = time.perf_counter() - start
    return {"median_ms": float(np.median(times) * 1e3), "p99_ms": float(np.percentile(times, 99) * 1e3)}


def flat_step(fn: Callable, example) -> tuple[Callable, Buffers]:
    """Jit `fn: tree -> tree` as `buffers -> buffers` with the input buffers donated."""
    flat = Flattener.of(example)

    def step(buffer, *args):
        return flat.pack(fn(flat.unpack(buffer), *args))

    return jax.jit(step, donate_argnums=0), flat.pack(example)


def bench_cells(hidden_sizes, input_size: int, calls: int) -> list[dict]:
    rows = []
    x = jax.random.normal(jax.random.PRNGKey(1), (input_size,))
    for name, (kind, options) in CELL_VARIANTS.items():
        for H in hidden_sizes:
            cell = make_cell(kind, input_size, H, key=jax.random.PRNGKey(0), **options)
            state, traces = cell.init_state(), cell.init_traces()
            dy = jnp.ones(cell.output_size)

            def plain(tree, x):
                c, s = tree
                return c, c.step(s, x)[0]

            def traced(tree, x):
                c, s, tr = tree
                s, tr, _ = c.step_traced(s, tr, x)
                return c, s, tr

            def traced_update(tree, x, dy=dy):
                c, s, tr = tree
                s, tr, _ = c.step_traced(s, tr, x)
                g = c.grads(s, tr, x, dy)
                return jax.tree.map(lambda p, q: p - 1e-6 * q, c, g).project(), s, tr

            row = {"cell": name, "hidden": H, "input": input_size}
            for label, fn, example in [
                ("step", plain, (cell, state)),
                ("step_traces", traced, (cell, state, traces)),
                ("step_traces_grad_update", traced_update, (cell, state, traces)),
            ]:
                step, buffer = flat_step(fn, example)
                row[label] = latency(step, buffer, x, calls=calls)
            row["traces_over_step"] = row["step_traces"]["median_ms"] / row["step"]["median_ms"]
            rows.append(row)
            print(
                f"{name:11s} H={H:4d}  step {row['step']['median_ms']*1e3:7.1f} µs   "
                f"+traces {row['step_traces']['median_ms']*1e3:7.1f} µs ({row['traces_over_step']:.2f}×)   "
                f"+grad+update {row['step_traces_grad_update']['median_ms']*1e3:7.1f} µs",
                flush=True,
            )
    return rows


#: Agent settings timed beside the plain step: the behaviour anchor (+ the clone's forward pass), AR(1)
#: exploration noise (+ the score through the previous step's traces) and the authors' reparameterised score.
VARIANT_CONFIGS = {"anchored": AgentConfig(anchor=1.0), "correlated": AgentConfig(noise_correlation=0.8),
                   "reparam": AgentConfig(score="reparam")}
#: The recommended profile's agent terms (an anchor and AR(1) noise), under which the encoder's cost is timed too.
RECOMMENDED_TERMS = AgentConfig(anchor=0.3, noise_correlation=0.8)
FRAME_SHAPE = (96, 96, 3)  # CarRacing's


def encoder_latency(agent: Agent, config: AgentConfig, tuned: bool, calls: int) -> dict:
    """The latency of `agent`'s step under `config` on CarRacing-sized frames through a CNN encoder
    (`rtrrl.autoencoder.ConvEncoder`): frozen (inside the jitted step, as fine-tuning runs it) or `tuned`
    (`rtrrl.encoded.EncodedNet` actor and critic, the gradient truncated to the current step)."""
    from rtrrl.autoencoder import ConvEncoder
    from rtrrl.encoded import encoded

    variant = dataclasses.replace(agent, config=config)
    encoder = ConvEncoder(FRAME_SHAPE, agent.obs_size, key=jax.random.PRNGKey(2))
    actor = variant.new_actor(jax.random.PRNGKey(3))
    actor, encode = (encoded(encoder, actor, FRAME_SHAPE), None) if tuned else (actor, lambda obs: encoder(obs))
    state = variant.init(jax.random.PRNGKey(0), actor=actor)
    compiled = variant.compile(state, encode=encode)
    frame = jax.random.uniform(jax.random.PRNGKey(1), FRAME_SHAPE)
    args = (frame, jnp.float32(0.1), jnp.bool_(False), jnp.bool_(False), frame)
    return latency(lambda b, *a: compiled.step(b, *a)[0], compiled.pack(state), *args, calls=calls)


def variant_latency(agent: Agent, config: AgentConfig, args, calls: int) -> dict:
    """The latency of `agent`'s step under `config` instead of its own."""
    variant = dataclasses.replace(agent, config=config)
    state = variant.init(jax.random.PRNGKey(0))
    compiled = variant.compile(state)
    return latency(lambda b, *a: compiled.step(b, *a)[0], compiled.pack(state), *args, calls=calls)


def bench_agent(hidden_sizes, input_size: int, calls: int, n_vmapped: int = 5) -> list[dict]:
    """The full RTRRL step (actor + critic + traces + TD(λ) + update), flat buffers, no encoder."""
    rows = []
    x = jax.random.normal(jax.random.PRNGKey(1), (input_size,))
    args = (x, jnp.float32(0.1), jnp.bool_(False), jnp.bool_(False), x)
    for name, (kind, options) in CELL_VARIANTS.items():
        for H in hidden_sizes:
            if kind == "ctrnn" and options.get("rule") == "rtrl" and H > 64:
                continue  # O(H³) per step: for small H and as an oracle only
            agent = Agent.create(input_size, [-1.0, 0.0, 0.0], [1.0, 1.0, 1.0], cell=kind, hidden_size=H,
                                 config=AgentConfig(), **options)
            states = [agent.init(jax.random.PRNGKey(i)) for i in range(n_vmapped)]
            single = agent.compile(states[0])
            step_single = lambda b, *a, single=single: single.step(b, *a)[0]
            row = {"cell": name, "hidden": H, "input": input_size}
            row["agent_step"] = latency(step_single, single.pack(states[0]), *args, calls=calls)

            def separate(buffers, *a, single=single):
                return [single.step(b, *a)[0] for b in buffers]

            row[f"{n_vmapped}_separate"] = latency(separate, [single.pack(s) for s in states], *args, calls=calls // 5)
            batched = agent.compile(states[0], vmapped=True)
            stacked = jax.tree.map(lambda *b: jnp.stack(b), *[single.pack(s) for s in states])
            batch_args = tuple(jnp.stack([a] * n_vmapped) for a in args)
            row[f"{n_vmapped}_vmapped"] = latency(lambda b, *a, batched=batched: batched.step(b, *a)[0], stacked,
                                                  *batch_args, calls=calls // 5)
            row["vmapped_over_single"] = row[f"{n_vmapped}_vmapped"]["median_ms"] / row["agent_step"]["median_ms"]
            for variant, config in VARIANT_CONFIGS.items():
                row[f"agent_step_{variant}"] = variant_latency(agent, config, args, calls)
                row[f"{variant}_over_plain"] = (row[f"agent_step_{variant}"]["median_ms"]
                                                / row["agent_step"]["median_ms"])
            for label, config in (("", AgentConfig()), ("_recommended_terms", RECOMMENDED_TERMS)):
                for tuned in (False, True):
                    key = f"agent_step_encoder_{'tuned' if tuned else 'frozen'}{label}"
                    row[key] = encoder_latency(agent, config, tuned, max(calls // 10, 20))
                row[f"tuned_over_frozen{label}"] = (row[f"agent_step_encoder_tuned{label}"]["median_ms"]
                                                    / row[f"agent_step_encoder_frozen{label}"]["median_ms"])
            rows.append(row)
            print(
                f"{name:11s} H={H:4d}  agent step {row['agent_step']['median_ms']:.3f} ms "
                f"(p99 {row['agent_step']['p99_ms']:.3f})   {n_vmapped} separate "
                f"{row[f'{n_vmapped}_separate']['median_ms']:.3f} ms   {n_vmapped} vmapped "
                f"{row[f'{n_vmapped}_vmapped']['median_ms']:.3f} ms ({row['vmapped_over_single']:.2f}× one)   "
                f"anchored {row['agent_step_anchored']['median_ms']:.3f} ms ({row['anchored_over_plain']:.2f}×)   "
                f"correlated noise {row['agent_step_correlated']['median_ms']:.3f} ms "
                f"({row['correlated_over_plain']:.2f}×)   "
                f"reparam {row['agent_step_reparam']['median_ms']:.3f} ms ({row['reparam_over_plain']:.2f}×)   "
                f"96×96 frames, encoder frozen → tuned {row['agent_step_encoder_frozen']['median_ms']:.3f} → "
                f"{row['agent_step_encoder_tuned']['median_ms']:.3f} ms ({row['tuned_over_frozen']:.2f}×), "
                f"with an anchor and ρ 0.8 {row['agent_step_encoder_frozen_recommended_terms']['median_ms']:.3f} → "
                f"{row['agent_step_encoder_tuned_recommended_terms']['median_ms']:.3f} ms "
                f"({row['tuned_over_frozen_recommended_terms']:.2f}×)",
                flush=True,
            )
    return rows


def _per_step(fn: Callable, steps: int) -> dict:
    times = np.empty(steps)
    for i in range(steps):
        start = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - start
    return _summary(times)


def _summary(times) -> dict:
    return {"median_ms": float(np.median(times) * 1e3), "p99_ms": float(np.percentile(times, 99) * 1e3),
            "mean_ms": float(np.mean(times) * 1e3)}


def bench_linetracking(hidden: int, steps: int, cells=("ctrnn", "lru", "lrcssm")) -> list[dict]:
    """Simulator parts, the MCAP logging overhead, and the closed loop sim + DVS + agent (with the event-frame
    encoder inside the jitted step), driven by `rtrrl.train.online.run_online` (the fine-tuning code path)."""
    import tempfile

    from rtrrl.envs.line_tracking import FRAME_SHAPE, LineTracking, LineTrackingConfig, make_linetracking
    from rtrrl.logs.writer import McapRecorder
    from rtrrl.model import ModelSpec
    from rtrrl.tasks import TASKS
    from rtrrl.train.online import run_online

    rows = []
    env = LineTracking(LineTrackingConfig(max_lap_steps=steps + 1))
    env.reset(seed=0)
    action = np.array([0.05, 0.4, 0.0])
    rows.append({"part": "camera_render",
                 **_per_step(lambda: env.camera.render(env.texture, env.x, env.y, env.yaw), steps)})
    image = env.image
    rows.append({"part": "event_camera", **_per_step(lambda: env.dvs(image), steps)})
    rows.append({"part": "sim_step (dynamics + camera + DVS + reward)", **_per_step(lambda: env.step(action), steps)})
    with tempfile.TemporaryDirectory() as folder:
        logged = McapRecorder(LineTracking(LineTrackingConfig(max_lap_steps=steps + 1)), Path(folder) / "b.mcap", {})
        logged.reset(seed=0)
        rows.append({"part": "sim_step + MCAP log (event frame every 10th)",
                     **_per_step(lambda: logged.step(action), steps)})
        logged.close()
    for cell in cells:
        spec = ModelSpec(cell, hidden, TASKS["linetracking"].action_scale, (*FRAME_SHAPE, 2), obs_max=1.0)
        model = spec.build(jax.random.PRNGKey(0))
        agent = Agent(spec.policy, AgentConfig(), spec.input_size, cell, hidden, ())
        state = agent.init(jax.random.PRNGKey(0), actor=model.actor)
        compiled = agent.compile(state, encode=lambda obs, model=model: model.encode(obs))
        sim = make_linetracking(LineTrackingConfig(max_lap_steps=500))
        buffers, _ = run_online(sim, compiled, compiled.pack(state), steps=200)  # compile + warm up
        walls, agents = [], []
        for _ in range(5):  # the median of 5 blocks: one block can catch a noisy neighbour
            start = time.perf_counter()
            buffers, laps = run_online(sim, compiled, buffers, steps=steps // 5)
            walls.append((time.perf_counter() - start) / (steps // 5) * 1e3)
            agents.append(sum(lap["agent_seconds"] for lap in laps) / max(sum(lap["steps"] for lap in laps), 1) * 1e3)
        wall, agent_ms = float(np.median(walls)), float(np.median(agents))
        rows.append({"part": "closed_loop", "cell": cell, "hidden": hidden, "median_block_ms": wall,
                     "block_ms": walls, "agent_ms": agent_ms, "real_time_factor_at_100Hz": 10.0 / wall})
        print(f"closed loop {cell:7s} H={hidden}: {wall:.3f} ms/step (agent {agent_ms:.3f} ms) = "
              f"{10.0 / wall:.1f}× real time", flush=True)
    for row in rows[:4]:
        print(f"{row['part']:45s} median {row['median_ms']:.3f} ms (p99 {row['p99_ms']:.3f})")
    return rows


def bench_carracing(tracks, steps: int) -> list[dict]:
    """gymnasium's CarRacing-v3 against `rtrrl.envs.fast_carracing` on the same tracks, driven by the scripted
    driver: env.step and env.reset wall times (`gym.make` wrappers included), one env at a time, which goes
    first alternating by track; and whether every observation, reward, termination and info matched."""
    import gymnasium as gym

    from rtrrl.envs.fast_carracing import FAST_CARRACING_ID

    ids = {"stock": "CarRacing-v3", "fast": FAST_CARRACING_ID}
    step_times, reset_times = {name: [] for name in ids}, {name: [] for name in ids}
    identical = True
    for k, seed in enumerate(tracks):
        outputs = {}
        for name in list(ids)[:: 1 if k % 2 == 0 else -1]:
            outputs[name] = _drive_carracing(gym.make(ids[name]), seed, steps, step_times[name], reset_times[name])
        identical &= outputs["stock"] == outputs["fast"]
    rows = [{"env": name, "id": ids[name], "steps": len(step_times[name]), "step": _summary(step_times[name]),
             "reset": _summary(reset_times[name])} for name in ids]
    stock, fast = rows
    ratio = {f"{part}_{stat}": stock[part][f"{stat}_ms"] / fast[part][f"{stat}_ms"]
             for part in ("step", "reset") for stat in ("median", "p99")}
    rows.append({"stock_over_fast": ratio, "identical": bool(identical)})
    for row in (stock, fast):
        print(f"{row['env']:5s} step median {row['step']['median_ms']:.3f} ms (p99 {row['step']['p99_ms']:.3f})   "
              f"reset median {row['reset']['median_ms']:.1f} ms")
    print(f"stock / fast: {', '.join(f'{k} {v:.2f}×' for k, v in ratio.items())}; identical outputs: {identical}",
          flush=True)
    return rows


def bench_carracing_finetune(laps: int, checkpoint: Path | None) -> tuple[list[dict], dict]:
    """The fine-tuning run of experiments/finetune.py (the paper's RTRRL table, `FINETUNE_SEED` every lap,
    seed 0, a checkpoint after every lap) for `laps` laps on each renderer, after an untimed 5-step lap that
    takes the process's one-off costs (JAX start-up, first compilations) off both. Per renderer: the run's
    wall time (its own compilation, resets and lap checkpoints included) and the laps' env and agent seconds
    (`run_online`'s split of each step); the agent's share is agent seconds over wall time. Without a
    checkpoint the model is the pipeline's (params.yaml `model`: CT-RNN with RFLO, H = 64, 32 latents),
    untrained. Returns (rows, the model used)."""
    import tempfile

    from rtrrl.checkpoint import load_model
    from rtrrl.config import FinetuneConfig
    from rtrrl.envs.carracing import FINETUNE_SEED, make_carracing
    from rtrrl.model import ModelSpec
    from rtrrl.tasks import CARRACING
    from rtrrl.train.lap_run import rtrrl_finetune

    task, config = CARRACING, FinetuneConfig(laps=laps).agent_config()
    if checkpoint is not None:
        spec, model, _ = load_model(checkpoint)
        used = {"checkpoint": str(checkpoint)}
    else:
        spec = ModelSpec("ctrnn", 64, task.action_scale, (96, 96, 3), latent=32, cell_options={"rule": "rflo"},
                         obs_max=task.obs_max)
        model = spec.build(jax.random.PRNGKey(0))
        used = {"checkpoint": None, "untrained": "spec.build(PRNGKey(0))"}
    used["spec"] = spec.to_json()

    def run(renderer: str, count: int, lap_steps: int = 1000) -> tuple[list[dict], float]:
        env = make_carracing(renderer=renderer, max_episode_steps=lap_steps)
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            try:
                summaries = rtrrl_finetune(env, spec, model, config, Path(folder), laps=count, seed=0,
                                           lap_track=lambda lap: FINETUNE_SEED, summed_info=task.summed_info,
                                           record=task.record, progress=False)
            finally:
                env.close()
            return summaries, time.perf_counter() - start

    run("fast", 1, lap_steps=5)
    rows = []
    for renderer in ("fast", "stock"):
        summaries, wall = run(renderer, laps)
        env_s, agent_s = (sum(lap[f"{part}_seconds"] for lap in summaries) for part in ("env", "agent"))
        steps = sum(lap["steps"] for lap in summaries)
        rows.append({"finetune": renderer, "laps": laps, "steps": steps, "wall_seconds": wall,
                     "env_seconds": env_s, "agent_seconds": agent_s, "other_seconds": wall - env_s - agent_s,
                     "agent_share": agent_s / wall, "env_share": env_s / wall,
                     "returns": [lap["return"] for lap in summaries]})
        print(f"fine-tune {renderer:5s} {laps} laps ({steps} steps): wall {wall:.1f} s, env {env_s:.1f} s, "
              f"agent {agent_s:.1f} s ({agent_s / wall:.0%} of the wall time)", flush=True)
    fast, stock = rows
    ratio = {f"{part}_seconds": stock[f"{part}_seconds"] / fast[f"{part}_seconds"] for part in ("wall", "env", "agent")}
    rows.append({"finetune_stock_over_fast": ratio, "same_returns": stock["returns"] == fast["returns"]})
    print(f"fine-tune stock / fast: {', '.join(f'{k} {v:.2f}×' for k, v in ratio.items())}; "
          f"same lap returns: {rows[-1]['same_returns']}", flush=True)
    return rows, used


def _drive_carracing(env, seed: int, steps: int, step_times: list, reset_times: list) -> list:
    """One episode of the scripted driver on track `seed`, timed; returns every output, frames as digests."""
    from rtrrl.envs.drivers import AverageHumanDriver

    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    reset_times.append(time.perf_counter() - start)
    driver = AverageHumanDriver(seed=seed)
    outputs = [(hashlib.blake2b(obs.tobytes()).digest(), info)]
    for _ in range(steps):
        action = driver(env)
        start = time.perf_counter()
        obs, reward, terminated, truncated, info = env.step(action)
        step_times.append(time.perf_counter() - start)
        outputs.append((hashlib.blake2b(obs.tobytes()).digest(), reward, terminated, truncated, info))
        if terminated or truncated:
            break
    env.close()
    return outputs


#: The observation of each task's demonstrations: (frame shape, values drawn from 0..high).
DEMO_FRAMES = {"carracing": ((96, 96, 3), 255), "linetracking": ((64, 128, 2), 1)}


def bench_bc(tasks, cells, batch_sizes, episodes: int, frames: int, epochs: int = 3) -> list[dict]:
    """Behaviour cloning's throughput on one core against the batch size: `epochs` epochs of `train_bc` (the first
    compiles and is not counted) on random demonstrations of the task's shape, with the pretraining defaults
    otherwise (windows of 32 frames carrying the recorded state, ±4-pixel shifts, validation, no selection).
    Frames/s counts training frames per second of the epoch's wall time, the recording pass and validation included."""
    from rtrrl.config import Params
    from rtrrl.stages import bc_config, model_spec
    from rtrrl.tasks import TASKS
    from rtrrl.train.bc import train_bc

    params = Params()
    rows = []
    for name in tasks:
        task, (shape, high) = TASKS[name], DEMO_FRAMES[name]
        rng = np.random.default_rng(0)
        low, top = np.asarray(task.action_low), np.asarray(task.action_high)
        demos = [(rng.integers(0, high + 1, (frames, *shape), dtype=np.uint8),
                  rng.uniform(low, top, (frames, len(low))).astype(np.float32)) for _ in range(episodes)]
        for cell in cells:
            spec = model_spec(params.model, task, cell, shape)
            for batch in batch_sizes:
                config = dataclasses.replace(bc_config(params, task), epochs=epochs, batch_size=batch, keep_best=False)
                _, history = train_bc(spec.build(jax.random.PRNGKey(0)), spec.policy, demos, config,
                                      key=jax.random.PRNGKey(1))
                seconds = float(np.median(np.diff([row["time"] for row in history])))
                trained = round((1 - config.val_fraction) * episodes * frames / config.seq_len) * config.seq_len
                rows.append({"task": name, "cell": cell, "batch": batch, "epoch_seconds": seconds,
                             "updates_per_epoch": -(-trained // (config.seq_len * batch)),
                             "frames_per_second": trained / seconds})
                print(f"{name:12s} {cell:7s} batch {batch:3d}: {seconds:6.1f} s per epoch, "
                      f"{trained / seconds:6.0f} frames/s, {rows[-1]['updates_per_epoch']} updates")
    return rows


def run_bc(args, core):
    rows = bench_bc(args.tasks, args.cells, args.batch, args.episodes, args.frames)
    write(args.out, args.which, rows, {"tasks": args.tasks, "cells": args.cells, "batch": args.batch,
                                       "episodes": args.episodes, "frames": args.frames, "core": core,
                                       "load_average_after": os.getloadavg()})


def machine() -> dict:
    return {
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "python": platform.python_version(),
        "processor": platform.processor() or platform.machine(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def write(out: Path, name: str, rows: list[dict], config: dict) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps({"benchmark": name, "config": config, "machine": machine(), "rows": rows}, indent=2))
    print(f"wrote {path}")
    return path


def run_linetracking(args, core):
    rows = [r for h in args.hidden for r in bench_linetracking(h, args.steps)]
    write(args.out, args.which, rows, {"hidden": args.hidden, "steps": args.steps, "core": core})


def run_carracing(args, core):
    rows = bench_carracing(args.tracks, args.steps)
    config = {"tracks": args.tracks, "steps": args.steps, "driver": "AverageHumanDriver(seed=track)", "core": core}
    if args.laps > 0:
        finetune_rows, config["finetune"] = bench_carracing_finetune(args.laps, args.checkpoint)
        rows += finetune_rows
        config["finetune"]["laps"] = args.laps
    config["load_average_after"] = os.getloadavg()  # wall times stretch on a shared, busy machine
    write(args.out, args.which, rows, config)


def step_config(args, core) -> dict:
    return {"hidden": args.hidden, "input": args.input, "calls": args.calls, "dtype": "float32", "core": core}


def run_cells(args, core):
    write(args.out, args.which, bench_cells(args.hidden, args.input, args.calls), step_config(args, core))


def run_agent(args, core):
    config = step_config(args, core) | {"vmapped": args.vmapped}
    write(args.out, args.which, bench_agent(args.hidden, args.input, args.calls, args.vmapped), config)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m rtrrl.bench", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="which", required=True)
    cells = sub.add_parser("cells", help="one cell step, with and without the online trace update")
    cells.add_argument("--hidden", type=int, nargs="+", default=[32, 64, 128])
    cells.add_argument("--input", type=int, default=32)
    cells.add_argument("--calls", type=int, default=2000, help="timed calls per measurement")
    agent = sub.add_parser("agent", help="the full RTRRL agent step; vmapped agents vs separate calls")
    agent.add_argument("--hidden", type=int, nargs="+", default=[32, 64, 128])
    agent.add_argument("--input", type=int, default=32)
    agent.add_argument("--calls", type=int, default=2000)
    agent.add_argument("--vmapped", type=int, default=5, help="agents side by side")
    line = sub.add_parser("linetracking", help="simulator, event camera, MCAP logging and the closed loop")
    line.add_argument("--hidden", type=int, nargs="+", default=[64])
    line.add_argument("--steps", type=int, default=3000)
    racing = sub.add_parser("carracing", help="stock vs fast CarRacing-v3: step and reset wall time, same outputs")
    racing.add_argument("--tracks", type=int, nargs="+", default=[0, 1, 2], help="track seeds")
    racing.add_argument("--steps", type=int, default=1000, help="steps per track (one episode at most)")
    racing.add_argument("--laps", type=int, default=10, help="fine-tuning laps per renderer (0: no fine-tuning run)")
    racing.add_argument("--checkpoint", type=Path, default=None,
                        help="pretrained model to fine-tune (default: the pipeline's model, untrained)")
    bc = sub.add_parser("bc", help="behaviour cloning's frames per second against the batch size")
    bc.add_argument("--tasks", nargs="+", choices=sorted(DEMO_FRAMES), default=sorted(DEMO_FRAMES))
    bc.add_argument("--cells", nargs="+", default=["lrcssm"])
    bc.add_argument("--batch", type=int, nargs="+", default=[2, 4, 8, 16, 32])
    bc.add_argument("--episodes", type=int, default=3, help="random demonstrations (CarRacing's: 3)")
    bc.add_argument("--frames", type=int, default=1000, help="frames per demonstration")
    for p in (cells, agent, line, racing, bc):
        p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder for the JSON file")
        p.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    cells.set_defaults(run=run_cells)
    agent.set_defaults(run=run_agent)
    line.set_defaults(run=run_linetracking)
    racing.set_defaults(run=run_carracing)
    bc.set_defaults(run=run_bc)
    args = parser.parse_args(argv)
    core = None if args.all_cores else pin_to_one_core()
    args.run(args, core)


if __name__ == "__main__":
    main()
