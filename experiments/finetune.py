"""Fine-tuning of a pretrained policy, lap by lap (resumable), on CarRacing or LineTracking: RTRRL, or the PPO
baseline with --algo ppo (the RTRRL group's γ, λ, learning rates, entropy and penalty apply to both).

    python experiments/finetune.py --checkpoint checkpoints/pretrain/lru_0.eqx --out runs/finetune/lru_0 --laps 10
    python experiments/finetune.py ... --algo ppo --ppo-epochs 4 --chunk 32      # recurrent PPO baseline
    python experiments/finetune.py ... --shift-delta 0.2 --shift-after 10000     # distribution shift
    python experiments/finetune.py ... --set finetune.actor_lr=1e-5              # any params.yaml key
    python experiments/finetune.py --task linetracking --checkpoint checkpoints/linetracking/pretrain/lrcssm_0.eqx \\
        --out runs/linetracking/finetune/lrcssm_0 --laps 10 [--shift-delta 0.1 --shift-after 10000 --sun]

Defaults are params.yaml's, as for `dvc repro` (--params FILE starts from another). With --shift-delta
(or --sun) the run is the shift stage: --laps then sets its laps. Rerunning the same command after a crash
continues from the last finished lap. A LineTracking run writes its MCAP log to OUT/log.mcap (a resumed run
to OUT/log.from-lap-NNN.mcap, so that no log is overwritten).
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import (
    ENV_FLAGS,
    FINETUNE_FLAGS,
    PPO_FLAGS,
    add_cores_flag,
    add_groups,
    command_parser,
    pin_unless_all_cores,
    run_command,
)
from rtrrl.cli import Flag, params_from_args
from rtrrl.stages import SHIFTED, run_finetune
from rtrrl.tasks import TASKS

RUN_FLAGS = [
    Flag("--laps", "laps", "laps to drive"),
    Flag("--track-seed", "env.finetune_track", "CarRacing track of every lap (with --track-per-seed: + 1000·seed)"),
    Flag("--track-per-seed", "env.track_per_seed", "CarRacing: seed s on track --track-seed + 1000·s"),
]
SHIFT_FLAGS = [
    Flag("--shift-delta", "shift_delta", "steering offset δ_s (CarRacing: action units; LineTracking: rad); "
         "given: the shift stage"),
    Flag("--shift-after", "shift_after", "N_s: total steps before the shift"),
]


def stage_of(args) -> str:
    if args.algo == "ppo":
        return "ppo"
    if args.sun:
        return "shift_sun"
    return "shift" if args.flag_shift_delta is not None else "finetune"


def parse_args(argv=None):
    """The arguments, with `params`: params.yaml (or --params) with the flags' keys set."""
    parser = command_parser(__doc__)
    parser.add_argument("--checkpoint", type=Path, required=True, help="pretrained model (experiments/pretrain.py)")
    parser.add_argument("--out", type=Path, required=True, help="run folder (laps.jsonl, state.npz, actor.eqx)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--summary", type=Path, help="JSON file for the lap summaries (DVC metrics)")
    add_cores_flag(parser)
    parser.add_argument("--algo", choices=["rtrrl", "ppo"], default="rtrrl", help="the fine-tuning algorithm")
    parser.add_argument("--sun", action="store_true",
                        help="LineTracking: a bright drifting patch and brightness flicker (the shift_sun stage)")
    flags = add_groups(parser, {"run": RUN_FLAGS, **ENV_FLAGS, "distribution shift": SHIFT_FLAGS,
                                "RTRRL (the paper profile: the paper's table)": FINETUNE_FLAGS,
                                "PPO baseline (--algo ppo; γ, λ (GAE), learning rates, entropy, penalty: above)":
                                    PPO_FLAGS})
    args = parser.parse_args(argv)
    args.stage = stage_of(args)
    args.params = params_from_args(parser, args, flags, TASKS[args.task],
                                   {"laps": "shift_laps"} if args.stage in SHIFTED else None)
    return args


def main(argv=None):
    args = parse_args(argv)
    task = TASKS[args.task]
    pin_unless_all_cores(args)
    result = run_finetune(args.params, task, None, args.seed, stage=args.stage, checkpoint=args.checkpoint,
                          out=args.out, summary=args.summary)
    for lap in result["laps"]:
        print(f"lap {lap['lap']}: return {lap['return']:.1f}{task.lap_note(lap)}, {lap['steps']} steps, "
              f"agent {lap['agent_seconds']:.1f}s / env {lap['env_seconds']:.1f}s")


if __name__ == "__main__":
    run_command(main)
