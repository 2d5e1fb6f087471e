"""Command-line pieces shared by the experiment entry points: the flags that set params keys (rtrrl.cli), in
groups, and the parser start every command shares."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from experiments.profiles import profile_file
from rtrrl.checkpoint import CheckpointError
from rtrrl.cli import Flag, add_flags, add_params_arguments, default_params, params_from_args
from rtrrl.config import ConfigError, Params
from rtrrl.data.checked_npz import DemoFormatError
from rtrrl.logs.reader import RunLogError
from rtrrl.runtime import exit_with_parent, pin_to_one_core
from rtrrl.tasks import DEFAULT_TASK, TASKS

#: What a command reports in one line with exit code 1, not as a traceback: an input that is not what it should be
#: (a checkpoint, a lap checkpoint, params, demonstrations, a run log) or a run whose numbers are not a result
#: (`rtrrl.train.lap_run.RunDiverged`, a FloatingPointError: a non-finite state is never checkpointed).
ONE_LINE_ERRORS = (CheckpointError, ConfigError, DemoFormatError, RunLogError, FloatingPointError)


def run_command(main, argv=None):
    """`main(argv)` with the `ONE_LINE_ERRORS` as `error: MESSAGE` and exit code 1 (the commands' `__main__`)."""
    try:
        return main(argv)
    except ONE_LINE_ERRORS as err:
        sys.exit(f"error: {err}")

RENDERER_FLAG = Flag("--renderer", "env.renderer", "CarRacing renderer: fast (ours: byte-identical frames, ≈ 3× "
                     "faster steps) or stock (gymnasium's CarRacing-v3)")
EVENT_FRAME_FLAG = Flag("--event-frame-every", "linetracking.event_frame_every", "log every N-th event frame (0: none)")
PENALTY_K_FLAG = Flag("--penalty-k", "env.penalty_k", "centreline penalty factor k")
ENV_FLAGS = {
    "CarRacing": [PENALTY_K_FLAG,
                  Flag("--penalty-mode", "env.penalty_mode", "the learners' centreline penalty: the hull's distance "
                       "(ours), the mean wheel distance or log(1 + the hull's) (the authors' versions)"),
                  Flag("--penalty-double-count", "env.penalty_double_count", "the learners' penalty counted twice, as "
                       "the authors' code does (evaluations count it once)"),
                  Flag("--lap-steps", "env.lap_steps", "step limit of one lap (episode)"), RENDERER_FLAG,
                  Flag("--tile-shaping", "env.tile_shaping", "learners add potential-based shaping of the tile reward "
                       "(returns and logs stay the environment's)"),
                  Flag("--eval-every-lap", "env.eval_every_lap", "fine-tuning evaluates the mode on the evaluation "
                       "tracks after every lap (laps.jsonl: eval_returns, eval_median_return)")],
    "LineTracking": [
        Flag("--layout", "linetracking.layout", "line layout"),
        Flag("--d-max", "linetracking.d_max", "operator intervention distance (m)"),
        Flag("--max-lap-steps", "linetracking.max_lap_steps", "a lap that takes longer is cut"),
        EVENT_FRAME_FLAG,
    ],
}
SIGMA_MAX_FLAG = Flag("--sigma-max", "finetune.sigma_max", "σ cap of the behaviour policy while fine-tuning (RTRRL "
                      "and PPO); unset: the model's")
FINETUNE_FLAGS = [
    Flag("--gamma", "finetune.gamma", "γ"),
    Flag("--lambda", "finetune.lam", "λ of the actor's and the critic's traces (PPO: of GAE)", aliases=("--lam",)),
    Flag("--actor-lr", "finetune.actor_lr"),
    Flag("--critic-lr", "finetune.critic_lr"),
    Flag("--warmup-steps", "finetune.warmup_steps", "linear actor-lr warmup from 0"),
    Flag("--delay-steps", "finetune.delay_steps", "actor lr 0 for the first N steps (the critic learns first)"),
    Flag("--decay", "finetune.decay", "actor-lr decay"),
    Flag("--decay-steps", "finetune.decay_steps"),
    Flag("--entropy", "finetune.entropy", "η_H"),
    Flag("--penalty", "finetune.penalty", "β of the parameter-change penalty"),
    Flag("--adam", "finetune.adam", "Adam on the ascent direction of both networks instead of plain SGD"),
    SIGMA_MAX_FLAG,
    Flag("--noise-correlation", "finetune.noise_correlation", "ρ of RTRRL's AR(1) exploration noise within an "
         "episode (a deviation lasts ≈ 1/(1 − ρ) steps; each sample keeps its σ); 0: white noise"),
    Flag("--score", "finetune.score", "RTRRL's actor gradient of log π: textbook (the score of the sample taken) or "
         "reparam (the authors': at the reparameterised sample, its noise held fixed)"),
    Flag("--encoder", "finetune.encoder", "RTRRL fine-tunes the CNN encoder too (tuned: the gradient of log π and v̂ "
         "through the current frame) or not (frozen)"),
]
PPO_FLAGS = [
    Flag("--clip", "ppo.clip", "ε of the clipped probability ratio"),
    Flag("--ppo-epochs", "ppo.epochs", "passes over each lap's rollout"),
    Flag("--chunk", "ppo.chunk", "truncated-BPTT length (steps)"),
    Flag("--minibatch", "ppo.minibatch", "chunks per gradient step"),
    Flag("--max-grad-norm", "ppo.max_grad_norm"),
]


#: The settings of the experiment commands, as of the pipeline's stages: the repository's params.yaml.
PARAMS_YAML = Path(__file__).resolve().parents[1] / "params.yaml"


def shown_params(default: Path | None) -> Params:
    """What a command's flags show as their defaults: its default params file's values (the paper profile when
    the file is missing or bad: the command itself then says why)."""
    try:
        return default_params(default)
    except ConfigError:
        return Params()


def command_parser(doc: str, params: Path | None | bool = True) -> argparse.ArgumentParser:
    """A parser with the module docstring as its description, --task, --params (default: the file `params`; True: the
    repository's params.yaml, `PARAMS_YAML`; None: the paper profile, for the study scripts, whose archived commands
    assume it) and --set."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sorted(TASKS), default=DEFAULT_TASK)
    add_params_arguments(parser, PARAMS_YAML if params is True else params)
    return parser


def study_params(parser: argparse.ArgumentParser, args: argparse.Namespace, eval_every_lap: bool):
    """A study's params: --params (else the paper profile), --profile's overrides on top, then --set, with
    env.eval_every_lap as given (a study judges its runs once, after their laps, unless asked)."""
    profile = profile_file(args.profile) if args.profile else None
    params = params_from_args(parser, args, [], TASKS[DEFAULT_TASK], profile=profile)
    return dataclasses.replace(params, env=dataclasses.replace(params.env, eval_every_lap=eval_every_lap))


def exit_unless_clones(parser: argparse.ArgumentParser, checkpoints: Path, cells: list[str], seeds: list[int]):
    """Exit with one line naming the clones (CELL_SEED.eqx) missing from `checkpoints` and the command that
    makes them."""
    missing = [f"{c}_{s}.eqx" for c in cells for s in seeds if not (checkpoints / f"{c}_{s}.eqx").exists()]
    if missing:
        parser.exit(1, f"error: {checkpoints}: missing {', '.join(missing)}; make them with: "
                       f"python experiments/studies/clone_study.py\n")


def add_cores_flag(parser: argparse.ArgumentParser) -> None:
    """--all-cores: the command's process is pinned to one core unless given (`pin_unless_all_cores`)."""
    parser.add_argument("--all-cores", action="store_true",
                        help="use every core (default: one, so that the results do not depend on the core count)")


def pin_unless_all_cores(args: argparse.Namespace) -> None:
    """Pin the process to one core (rtrrl.runtime.pin_to_one_core) unless --all-cores; call before JAX computes."""
    if not args.all_cores:
        pin_to_one_core()


def _pin_worker(cores) -> None:
    """Pool initializer: each worker takes its own core (workers that pick the idlest core at once pick the same)
    and ends with the study that spawned it."""
    exit_with_parent()
    pin_to_one_core(cores.get())


def pinned_pool(jobs: int) -> ProcessPoolExecutor:
    """`jobs` spawned worker processes side by side, each pinned to a core of its own (even the only one)."""
    context = get_context("spawn")
    cores = context.Queue()
    for i in range(max(jobs, 1)):
        cores.put(i)
    return ProcessPoolExecutor(max(jobs, 1), mp_context=context, initializer=_pin_worker, initargs=(cores,))


def add_groups(parser: argparse.ArgumentParser, groups: dict[str, list[Flag]]) -> list[Flag]:
    """Each group of flags under its title, showing the defaults of the params the parser starts from; returns all
    of them."""
    base = shown_params(parser.get_default("params_default"))
    for title, flags in groups.items():
        add_flags(parser.add_argument_group(title), flags, base)
    return [flag for flags in groups.values() for flag in flags]
