"""Evaluate a CarRacing policy (pretrained or fine-tuned) with its mode action on fixed, unseen tracks.

    python experiments/evaluate.py --checkpoint checkpoints/pretrain/lru_0.eqx --out metrics/eval/lru_0.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from common import write_json

from rtrrl.checkpoint import load_model
from rtrrl.envs.carracing import EVAL_SEEDS, make_carracing, trajectory_point
from rtrrl.train.bc import as_input
from rtrrl.train.evaluate import evaluate


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="JSON with per-track returns")
    parser.add_argument("--trajectories", type=Path, help=".npz with each track's (x, y, on_road) per step")
    parser.add_argument("--tracks", type=int, nargs="+", default=list(EVAL_SEEDS))
    parser.add_argument("--penalty-k", type=float, default=0.1)
    parser.add_argument("--lap-steps", type=int, default=1000, help="step limit of one lap (episode)")
    args = parser.parse_args(argv)

    spec, model, meta = load_model(args.checkpoint)
    env = make_carracing(args.penalty_k, max_episode_steps=args.lap_steps)
    encode = lambda obs: model.encoder(as_input(obs))
    results = []
    for track in tqdm(args.tracks, desc="evaluate", unit="track"):
        (r,) = evaluate(env, model.actor, spec.policy, [track], encode=encode, record=trajectory_point)
        results.append(r)
    rows = [{"track_seed": r["seed"], "return": r["return"], "return_standard": r["info"].get("reward_standard", 0.0),
             "steps": r["steps"], "lap_finished": bool(r["info"].get("lap_finished", 0.0)),
             "off_road_fraction": 1.0 - float(np.mean([p[2] for p in r["trace"]]))} for r in results]
    summary = {"checkpoint": str(args.checkpoint), "cell": spec.cell, "stage": meta.get("stage"), "tracks": rows,
               "median_return": float(np.median([r["return"] for r in rows])),
               "median_return_standard": float(np.median([r["return_standard"] for r in rows]))}
    write_json(args.out, summary)
    if args.trajectories:
        args.trajectories.parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.trajectories, **{f"track_{r['seed']}": np.asarray(r["trace"], np.float32) for r in results})
    print(f"{spec.cell}: median return {summary['median_return']:.1f} "
          f"(standard {summary['median_return_standard']:.1f}) over {len(rows)} tracks")


if __name__ == "__main__":
    main()
