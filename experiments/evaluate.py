"""Evaluate a policy (pretrained or fine-tuned) with its mode action (or sampled actions), without learning.

    python experiments/evaluate.py --checkpoint checkpoints/pretrain/lru_0.eqx --out metrics/eval/lru_0.json
    python experiments/evaluate.py --checkpoint checkpoints/pretrain/lru_0.eqx --out ... --sample-seed 1
    python experiments/evaluate.py --task linetracking --checkpoint ... --out ... --laps 3 --log runs/eval.mcap

CarRacing: one episode on each of the fixed, unseen evaluation tracks. LineTracking: `--laps` consecutive
laps from the start line (a lap is an episode), logged to an MCAP file when `--log` is given. Defaults are
params.yaml's, as for `dvc repro` (--params FILE starts from another, --set KEY=VALUE sets any key).
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import (
    ENV_FLAGS,
    SIGMA_MAX_FLAG,
    add_cores_flag,
    add_groups,
    command_parser,
    pin_unless_all_cores,
    run_command,
)
from rtrrl.cli import Flag, params_from_args
from rtrrl.stages import run_evaluate
from rtrrl.tasks import TASKS

EPISODE_FLAGS = [
    Flag("--tracks", "env.eval_tracks", "CarRacing track seeds"),
    Flag("--laps", "linetracking.eval_laps", "LineTracking: consecutive laps"),
]


def parse_args(argv=None):
    """The arguments, with `params`: params.yaml (or --params) with the flags' keys set."""
    parser = command_parser(__doc__)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="JSON with per-episode returns")
    parser.add_argument("--trajectories", type=Path, help=".npz with each episode's trajectory per step")
    parser.add_argument("--seed", type=int, default=0, help="LineTracking: noise seed")
    parser.add_argument("--log", type=Path, help="LineTracking: MCAP run log to write")
    add_cores_flag(parser)
    parser.add_argument("--sample-seed", type=int, default=None,
                        help="sample the actions (what on-policy fine-tuning executes: σ capped at --sigma-max) "
                             "with this seed instead of taking the mode (the paper's evaluation)")
    flags = add_groups(parser, {"episodes": EPISODE_FLAGS, "sampled actions": [SIGMA_MAX_FLAG], **ENV_FLAGS})
    args = parser.parse_args(argv)
    args.params = params_from_args(parser, args, flags, TASKS[args.task])
    return args


def main(argv=None):
    args = parse_args(argv)
    pin_unless_all_cores(args)
    summary = run_evaluate(args.params, TASKS[args.task], None, args.seed, checkpoint=args.checkpoint, out=args.out,
                           trajectories=args.trajectories, log=args.log, sample_seed=args.sample_seed)
    print(f"{summary['cell']}: median return {summary['median_return']:.1f} over {len(summary['episodes'])} episodes")


if __name__ == "__main__":
    run_command(main)
