"""Evaluate a policy (pretrained or fine-tuned) with its mode action (or sampled actions), without learning.

    python experiments/evaluate.py --checkpoint checkpoints/pretrain/lru_0.eqx --out metrics/eval/lru_0.json
    python experiments/evaluate.py --checkpoint checkpoints/pretrain/lru_0.eqx --out ... --sample-seed 1
    python experiments/evaluate.py --task linetracking --checkpoint ... --out ... --laps 3 --log runs/eval.mcap

CarRacing: one episode on each of the fixed, unseen evaluation tracks. LineTracking: `--laps` consecutive
laps from the start line (a lap is an episode), logged to an MCAP file when `--log` is given.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from common import add_task_arguments, make_env, write_json

from rtrrl.checkpoint import load_model
from rtrrl.envs.carracing import EVAL_SEEDS
from rtrrl.tasks import TASKS
from rtrrl.train.evaluate import evaluate


def summarise(task: str, result: dict) -> dict:
    info = result["info"]
    row = {"seed": result["seed"], "return": result["return"], "steps": result["steps"],
           "lap_finished": bool(info.get("lap_finished", 0.0)), "sigma": result["sigma"],
           **TASKS[task].summarise_trace(result["trace"])}
    if task == "carracing":
        return row | {"return_standard": info.get("reward_standard", 0.0)}
    return row | {"interventions": int(info.get("intervention", 0)),
                  "mean_distance": info.get("distance", 0.0) / max(result["steps"], 1)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="JSON with per-episode returns")
    parser.add_argument("--trajectories", type=Path, help=".npz with each episode's trajectory per step")
    parser.add_argument("--tracks", type=int, nargs="+", default=list(EVAL_SEEDS), help="CarRacing track seeds")
    parser.add_argument("--laps", type=int, default=3, help="LineTracking: consecutive laps")
    parser.add_argument("--seed", type=int, default=0, help="LineTracking: noise seed")
    parser.add_argument("--log", type=Path, help="LineTracking: MCAP run log to write")
    parser.add_argument("--sample-seed", type=int, default=None,
                        help="sample the actions (what on-policy fine-tuning executes) with this seed instead of "
                             "taking the mode (the paper's evaluation)")
    add_task_arguments(parser)
    args = parser.parse_args(argv)

    task = TASKS[args.task]
    spec, model, meta = load_model(args.checkpoint)
    run = {"stage": "evaluate", "cell": spec.cell, "seed": args.seed, "checkpoint": str(args.checkpoint),
           "params": json.dumps(vars(args), default=str)}
    env = make_env(args, log=args.log, run=run)
    seeds = args.tracks if args.task == "carracing" else [args.seed] + [None] * (args.laps - 1)
    results = []
    try:
        for i, seed in enumerate(tqdm(seeds, desc="evaluate", unit="episode")):
            key = None if args.sample_seed is None else jax.random.fold_in(jax.random.PRNGKey(args.sample_seed), i)
            (r,) = evaluate(env, model.actor, spec.policy, [seed], encode=model.encode, record=task.record,
                            sample_key=key)
            results.append(r)
    finally:
        env.close()
    rows = [summarise(args.task, r) for r in results]
    summary = {"checkpoint": str(args.checkpoint), "cell": spec.cell, "stage": meta.get("stage"), "task": args.task,
               "actions": "mode" if args.sample_seed is None else f"sampled (seed {args.sample_seed})",
               "episodes": rows, "median_return": float(np.median([r["return"] for r in rows])),
               "total_return": float(np.sum([r["return"] for r in rows]))}
    if args.task == "carracing":
        summary["median_return_standard"] = float(np.median([r["return_standard"] for r in rows]))
    else:
        summary["interventions"] = int(sum(r["interventions"] for r in rows))
    write_json(args.out, summary)
    if args.trajectories:
        args.trajectories.parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.trajectories, **{f"episode_{i}": np.asarray(r["trace"], np.float32) for i, r in enumerate(results)})
    print(f"{spec.cell}: median return {summary['median_return']:.1f} over {len(rows)} episodes")


if __name__ == "__main__":
    main()
