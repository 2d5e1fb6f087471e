"""Command-line pieces shared by the experiment entry points: the flags that set params keys (rtrrl.cli), in
groups, and the parser start every command shares."""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from rtrrl.cli import Flag, add_flags, add_params_arguments, params_from_args, profile_file
from rtrrl.runtime import exit_with_parent, pin_to_one_core
from rtrrl.tasks import DEFAULT_TASK, TASKS

RENDERER_FLAG = Flag("--renderer", "env.renderer", "CarRacing renderer: fast (ours: byte-identical frames, ≈ 3× "
                     "faster steps) or stock (gymnasium's CarRacing-v3)")
EVENT_FRAME_FLAG = Flag("--event-frame-every", "linetracking.event_frame_every", "log every N-th event frame (0: none)")
PENALTY_K_FLAG = Flag("--penalty-k", "env.penalty_k", "centreline penalty factor k")
ENV_FLAGS = {
    "CarRacing": [PENALTY_K_FLAG, Flag("--lap-steps", "env.lap_steps", "step limit of one lap (episode)"), RENDERER_FLAG,
                  Flag("--tile-shaping", "env.tile_shaping", "learners add potential-based shaping of the tile reward "
                       "(returns and logs stay the environment's)"),
                  Flag("--centre-shaping", "env.centre_shaping", "learners add potential-based shaping of the "
                       "centreline penalty: Φ = −k/(1−γ)·(distance from the centreline)"),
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
    Flag("--adam", "finetune.adam", "Adam on the ascent direction instead of plain SGD"),
    Flag("--critic-adam", "finetune.critic_adam", "Adam (or, with --no-critic-adam, SGD) for the critic only; "
         "unset: as --adam"),
    Flag("--actor-b1", "finetune.actor_b1", "Adam's β1 for the RTRRL actor: its steps follow the mean direction of "
         "the last ≈ 1/(1 − β1) steps"),
    Flag("--critic-init", "finetune.critic_init", "the critic's cell: fresh (random), or actor (a copy of the "
         "pretrained actor's cell, readout v̂ ≡ 0)"),
    Flag("--clip-norm", "finetune.clip_norm", "global-norm clip of the ascent direction"),
    Flag("--feedback", "finetune.feedback", "CT-RNN (RFLO): the output error through a fixed random B (feedback "
         "alignment) or the readout's Wᵀ"),
    Flag("--ctrnn-rule", "finetune.ctrnn_rule", "the CT-RNN's online rule while fine-tuning: rflo or rtrl (exact, "
         "O(H²·Z) memory); unset: the checkpoint's"),
    Flag("--natural-score", "finetune.natural_score", "scale the actor's score ∂log π/∂(μ, s) by σ² per action "
         "dimension (the Gaussian's natural gradient for μ); the actor lr then needs to be larger"),
    Flag("--learn-actions", "finetune.learn_actions", "the action dimensions RTRRL's actor learns (e.g. steer); the "
         "others' score is 0, so their readout rows keep the clone's values; unset: all"),
    Flag("--actor-bound", "finetune.actor_bound", "κ: overshooting-bounded SGD for the actor, step "
         "α/max(α·κ·max(|δ|,1)·‖e‖₁, 1) (stream AC(λ)); unset: off"),
    Flag("--critic-bound", "finetune.critic_bound", "κ of the critic's overshooting-bounded SGD; unset: off"),
    SIGMA_MAX_FLAG,
    Flag("--noise-correlation", "finetune.noise_correlation", "ρ of RTRRL's AR(1) exploration noise within an "
         "episode (a deviation lasts ≈ 1/(1 − ρ) steps; each sample keeps its σ); 0: white noise"),
]
PPO_FLAGS = [
    Flag("--clip", "ppo.clip", "ε of the clipped probability ratio"),
    Flag("--ppo-epochs", "ppo.epochs", "passes over each lap's rollout"),
    Flag("--chunk", "ppo.chunk", "truncated-BPTT length (steps)"),
    Flag("--minibatch", "ppo.minibatch", "chunks per gradient step"),
    Flag("--max-grad-norm", "ppo.max_grad_norm"),
]


def command_parser(doc: str) -> argparse.ArgumentParser:
    """A parser with the module docstring as its description, --task, --params and --set."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sorted(TASKS), default=DEFAULT_TASK)
    add_params_arguments(parser)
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
                       f"python experiments/clone_study.py\n")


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
    """Each group of flags under its title; returns all of them."""
    for title, flags in groups.items():
        add_flags(parser.add_argument_group(title), flags)
    return [flag for flags in groups.values() for flag in flags]
