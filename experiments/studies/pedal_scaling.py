"""Does the modified reward prefer a slower car? Evaluate each checkpoint's mode with its gas scaled by c
(a ← (steer, c·gas, brake), applied between the policy and the environment), per c and track.

    python experiments/studies/pedal_scaling.py \\
        --checkpoints experiments/studies/archive/2026-12-21_paper-like-clones/checkpoints/*.eqx \\
        --gas 0.5 0.75 1 1.25 --tracks 20000 10001 10002 10003 \\
        --out experiments/studies/archive/2026-12-21_pedal-scaling/val_loss_clones.json

Fine-tuning follows the local slope of the return in the policy's parameters; a clone whose return rises as
c falls below 1 is one for which "brake more, press less gas" is an improvement under this reward, so an
on-policy learner slowing it down is doing what the reward asks. Per checkpoint × track × c the JSON holds the
modified and the standard return, the mean speed and the fraction of steps off the road; the printed table
gives, per cell and c, the median over checkpoints × tracks, and how many checkpoints × tracks gain from less
gas (c < 1 beats c = 1), at this k and, from the same episodes, at the studies' other penalty scales k'
(`study_folder.medians_at_scales`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from experiments.common import ENV_FLAGS, add_groups, pinned_pool
from experiments.evaluate import EPISODE_FLAGS
from experiments.studies.study_folder import medians_at_scales, penalty_scales
from rtrrl.checkpoint import load_model
from rtrrl.cli import add_params_arguments, params_from_args
from rtrrl.stages import episode_row
from rtrrl.tasks import TASKS
from rtrrl.train.closed_loop import evaluate


class GasScale(gym.ActionWrapper):
    """a_gas ← c·a_gas (the environment's own box still clips it)."""

    def __init__(self, env: gym.Env, scale: float):
        super().__init__(env)
        self.scale = float(scale)

    def action(self, action):
        action = np.array(action, np.float64, copy=True)
        action[1] *= self.scale
        return action


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_params_arguments(parser)
    parser.add_argument("--checkpoints", type=Path, nargs="+", required=True,
                        help="pretrained or fine-tuned .eqx files")
    parser.add_argument("--gas", type=float, nargs="+", default=[0.5, 0.75, 1.0, 1.25], help="gas scales c (1: as is)")
    parser.add_argument("--out", type=Path, required=True, help="JSON with every episode")
    parser.add_argument("--jobs", type=int, default=2, help="checkpoints evaluated side by side, one core each")
    flags = add_groups(parser, {"episodes": EPISODE_FLAGS[:1], "CarRacing": ENV_FLAGS["CarRacing"]})
    args = parser.parse_args(argv)
    if 1.0 not in args.gas or any(c < 0 for c in args.gas):
        parser.error(f"--gas must hold 1 (the checkpoint as is) and no negative scale, got {args.gas}")
    missing = [str(c) for c in args.checkpoints if not c.is_file()]
    if missing:
        parser.error(f"--checkpoints: no such file: {', '.join(missing)}")
    args.params = params_from_args(parser, args, flags, TASKS["carracing"])
    if not args.params.env.penalty_k > 0:
        parser.error("--penalty-k (env.penalty_k) must be > 0: the table rescores the returns at other k")
    return args


def scaled_episodes(checkpoint: Path, params, scales: list[float]) -> dict:
    """{"cell", "checkpoint", "episodes": {str(c): [episode_row per evaluation track]}} for one checkpoint."""
    task = TASKS["carracing"]
    spec, net, _ = load_model(checkpoint)
    episodes = {}
    for c in scales:
        env = GasScale(task.make_env(params), c)
        try:
            results = evaluate(env, net.actor, spec.policy, task.eval_seeds(params, 0), encode=net.encode,
                               record=task.record)
        finally:
            env.close()
        episodes[str(c)] = [episode_row(task, r) for r in results]
    return {"cell": spec.cell, "checkpoint": str(checkpoint), "episodes": episodes}


def table(runs: list[dict], scales: list[float], k: float) -> list[str]:
    """Per cell and c: median modified return over checkpoints × tracks at k and the other scales k', speed, off
    road, and how many checkpoints × tracks score higher with this c than with c = 1 (at k)."""
    ks = penalty_scales(k)
    lines = ["| cell | gas × c | " + " | ".join(f"median return, k = {kk}" for kk in ks)
             + " | beats c = 1 (k = " + f"{k}) | speed | off road |", "|---|---|" + "---|" * (len(ks) + 3)]
    for cell in sorted({r["cell"] for r in runs}):
        mine = [r for r in runs if r["cell"] == cell]
        as_is = np.array([e["return"] for r in mine for e in r["episodes"]["1.0"]])
        for c in scales:
            eps = [e for r in mine for e in r["episodes"][str(c)]]
            modified = np.array([e["return"] for e in eps])
            beats = "" if c == 1.0 else f"{int(np.sum(modified > as_is))} of {len(eps)}"
            lines.append(f"| {cell} | {c:g} | " + " | ".join(f"{m:.1f}" for m in medians_at_scales(eps, k).values())
                         + f" | {beats} | {np.mean([e['mean_speed'] for e in eps]):.0f}"
                         + f" | {np.mean([e['off_road_fraction'] for e in eps]):.0%} |")
    return lines


def main(argv=None):
    args = parse_args(argv)
    scales = sorted(set(args.gas))
    with pinned_pool(args.jobs) as pool:
        futures = [pool.submit(scaled_episodes, c, args.params, scales) for c in args.checkpoints]
        runs = [f.result() for f in tqdm(futures, desc="checkpoints", unit="checkpoint")]
    k = args.params.env.penalty_k
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"penalty_k": k, "gas": scales, "runs": runs}, indent=1))
    lines = table(runs, scales, k)
    args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
