"""Is a fine-tuning result the update's direction, or only its size? Evaluate the clone, the fine-tuned actor,
and the clone moved by the same per-leaf distance in random directions (rtrrl.perturb), on the evaluation
episodes with the mode action.

    python experiments/studies/random_directions.py \\
        --clone experiments/studies/archive/2026-12-15_clones-selected-by-driving/checkpoints/lrcssm_0.eqx \\
        --tuned runs/X/actor.eqx --directions 4 --out X.directions.json

Prints one row per actor (returns per episode, median, mean speed). If the random rows stay at the clone's
level, the evaluation is smooth at that distance and the fine-tuned row's gain or loss is the direction's.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.common import ENV_FLAGS, add_cores_flag, add_groups, command_parser, pin_unless_all_cores
from experiments.evaluate import EPISODE_FLAGS
from rtrrl.checkpoint import load_model
from rtrrl.cli import params_from_args
from rtrrl.perturb import distance, random_directions
from rtrrl.stages import episode_row
from rtrrl.tasks import TASKS
from rtrrl.train.closed_loop import evaluate


def parse_args(argv=None):
    parser = command_parser(__doc__, params=None)  # a study: its archived commands start from the paper profile
    parser.add_argument("--clone", type=Path, required=True, help="the pretrained checkpoint (θ_pre)")
    parser.add_argument("--tuned", type=Path, required=True, help="the fine-tuned checkpoint (actor.eqx of a run)")
    parser.add_argument("--directions", type=int, default=4, help="random directions to evaluate")
    parser.add_argument("--direction-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="JSON with every actor's episodes")
    add_cores_flag(parser)
    flags = add_groups(parser, {"episodes": EPISODE_FLAGS, **ENV_FLAGS})
    args = parser.parse_args(argv)
    if args.directions < 0:
        parser.error(f"--directions must be ≥ 0, got {args.directions}")
    args.params = params_from_args(parser, args, flags, TASKS[args.task])
    return args


def main(argv=None):
    args = parse_args(argv)
    pin_unless_all_cores(args)
    task = TASKS[args.task]
    spec, clone, _ = load_model(args.clone)
    _, tuned, _ = load_model(args.tuned, expect={"cell": spec.cell})
    actors = {"clone": clone.actor, "fine-tuned": tuned.actor}
    for i, actor in enumerate(random_directions(clone.actor, tuned.actor, args.directions, args.direction_seed)):
        actors[f"random {i}"] = actor
    env = task.make_env(args.params)
    rows = {}
    try:
        for name, actor in tqdm(actors.items(), desc="actors", unit="actor"):
            results = evaluate(env, actor, spec.policy, task.eval_seeds(args.params, 0), encode=clone.encode,
                               record=task.record)
            rows[name] = [episode_row(task, r) for r in results]
    finally:
        env.close()
    moved = distance(clone.actor, tuned.actor)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"clone": str(args.clone), "tuned": str(args.tuned), "distance": moved,
                                    "actors": rows}, indent=1))
    print(f"‖θ_ft − θ_pre‖₂ = {moved:.4g}")
    for name, episodes in rows.items():
        returns = [e["return"] for e in episodes]
        speed = np.mean([e["mean_speed"] for e in episodes]) if "mean_speed" in episodes[0] else float("nan")
        shown = ", ".join(f"{r:.0f}" for r in returns)
        print(f"{name:>11}: {shown} (median {np.median(returns):.0f}; speed {speed:.0f})")


if __name__ == "__main__":
    main()
