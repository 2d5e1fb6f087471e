"""Record demonstrations.

    python experiments/demos.py --episodes 3 --frames 1000 --out data/carracing/demos
    python experiments/demos.py --driver human --episodes 3 --out data/carracing/human   # pygame window
    python experiments/demos.py --task linetracking --episodes 4 --frames 3000 --out data/linetracking/demos

CarRacing: one .npz per episode (rtrrl/data/carracing_demos.py). LineTracking: one MMDVS-LF session folder per
episode (one .npz per event frame, rtrrl/data/mmdvs.py) driven by scripted non-experts whose style and line
layout cycle through `--styles` and `--layouts`; each session's run is also logged to session_NNN/log.mcap
(rtrrl/recording.py). Defaults are params.yaml's, as for `dvc repro` (--params, --set as for every command).
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import EVENT_FRAME_FLAG, RENDERER_FLAG, add_groups, command_parser, run_command
from rtrrl.cli import Flag, params_from_args
from rtrrl.envs.carracing import DEMO_SEEDS
from rtrrl.stages import run_demos
from rtrrl.tasks import TASKS

DEMO_FLAGS = [
    Flag("--episodes", "episodes", "episodes (LineTracking: sessions)"),
    Flag("--frames", "frames", "frames per episode (at most)"),
    Flag("--seed", "demos.driver_seed", "seed of the scripted driver's noise"),
]
LINETRACKING_FLAGS = [
    Flag("--styles", "linetracking.styles", "driver styles, cycled"),
    Flag("--layouts", "linetracking.demo_layouts", "layouts, cycled"),
    EVENT_FRAME_FLAG,
]


def parse_args(argv=None):
    """The arguments, with `params`: params.yaml (or --params) with the flags' keys set; the recording
    options checked."""
    parser = command_parser(__doc__)
    parser.add_argument("--out", type=Path, required=True, help="folder for the episodes / sessions")
    parser.add_argument("--driver", choices=["scripted", "human"], default="scripted", help="CarRacing")
    parser.add_argument("--first-track", type=int, default=0, help="CarRacing: index into the demo track seeds")
    flags = add_groups(parser, {"demonstrations": DEMO_FLAGS, "CarRacing": [RENDERER_FLAG],
                                "LineTracking": LINETRACKING_FLAGS})
    args = parser.parse_args(argv)
    task = TASKS[args.task]
    params = args.params = params_from_args(parser, args, flags, task)
    recording = {}
    if args.driver == "human" or args.first_track:  # CarRacing's options
        episodes = task.setting(params, "episodes")
        if not 0 <= args.first_track <= len(DEMO_SEEDS) - episodes:
            parser.error(f"--first-track must leave {episodes} demo tracks (0..{len(DEMO_SEEDS) - 1})")
        recording = {"human": args.driver == "human", "first_track": args.first_track}
    if set(recording) - set(task.demo_options):
        parser.error(f"--driver human and --first-track are not {task.name}'s options")
    args.recording = recording
    return args


def main(argv=None):
    args = parse_args(argv)
    run_demos(args.params, TASKS[args.task], out=args.out, **args.recording)


if __name__ == "__main__":
    run_command(main)
