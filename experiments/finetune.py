"""RTRRL fine-tuning of a pretrained CarRacing policy on a fixed track, lap by lap (resumable).

    python experiments/finetune.py --checkpoint checkpoints/pretrain/lru_0.eqx --out runs/finetune/lru_0 --laps 10
    python experiments/finetune.py ... --shift-delta 0.2 --shift-after 10000     # distribution shift

Rerunning the same command after a crash continues from the last finished lap.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from common import add_agent_arguments, agent_config, write_json

from rtrrl.checkpoint import load_model
from rtrrl.envs.carracing import FINETUNE_SEED, SteeringShift, make_carracing, trajectory_point
from rtrrl.runtime import pin_to_one_core
from rtrrl.train.finetune import find_wrapper, finetune


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="pretrained model (experiments/pretrain.py)")
    parser.add_argument("--out", type=Path, required=True, help="run folder (laps.jsonl, state.npz, actor.eqx)")
    parser.add_argument("--laps", type=int, default=10)
    parser.add_argument("--lap-steps", type=int, default=1000, help="step limit of one lap (episode)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--track-seed", type=int, default=FINETUNE_SEED)
    parser.add_argument("--penalty-k", type=float, default=0.1, help="centreline penalty factor k")
    parser.add_argument("--shift-delta", type=float, default=0.0, help="steering offset δ_s (0: no shift)")
    parser.add_argument("--shift-after", type=int, default=10_000, help="N_s: total steps before the shift")
    parser.add_argument("--summary", type=Path, help="JSON file for the lap summaries (DVC metrics)")
    parser.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    add_agent_arguments(parser)
    args = parser.parse_args(argv)
    if not args.all_cores:
        pin_to_one_core()

    spec, model, _ = load_model(args.checkpoint)
    env = make_carracing(args.penalty_k, shift_delta=args.shift_delta, shift_after_steps=args.shift_after,
                         max_episode_steps=args.lap_steps)
    laps = finetune(
        env, spec, model, agent_config(args), args.out, laps=args.laps, seed=args.seed, track_seed=args.track_seed,
        summed_info=("reward_standard", "centre_distance", "steering_shifted"),
        record=trajectory_point, step_counter=lambda e: find_wrapper(e, SteeringShift),
    )
    if args.summary:
        write_json(args.summary, {"laps": laps, "final_return": laps[-1]["return"]})
    for lap in laps:
        print(f"lap {lap['lap']}: return {lap['return']:.1f} (standard {lap.get('reward_standard', 0):.1f}), "
              f"{lap['steps']} steps, agent {lap['agent_seconds']:.1f}s / env {lap['env_seconds']:.1f}s")


if __name__ == "__main__":
    main()
