"""Command-line pieces shared by the experiment entry points."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rtrrl.agent import AgentConfig
from rtrrl.config import FinetuneConfig
from rtrrl.envs.carracing import add_renderer_argument, make_carracing
from rtrrl.envs.line_tracking import LAYOUTS, LineTrackingConfig, SunConfig, make_linetracking
from rtrrl.logs.writer import McapRecorder
from rtrrl.tasks import TASKS
from rtrrl.train.ppo import PPOConfig


def add_agent_arguments(parser: argparse.ArgumentParser):
    g = parser.add_argument_group("RTRRL (defaults: the paper's table)")
    g.add_argument("--gamma", type=float, default=0.99)
    g.add_argument("--lambda", dest="lam", type=float, default=0.95, help="λ for actor and critic")
    g.add_argument("--actor-lr", type=float, default=1e-6)
    g.add_argument("--critic-lr", type=float, default=1e-5)
    g.add_argument("--warmup-steps", type=int, default=0, help="linear actor-lr warmup from 0")
    g.add_argument("--delay-steps", type=int, default=0,
                   help="actor lr 0 for the first N steps (the critic learns first)")
    g.add_argument("--decay", choices=["constant", "linear", "cosine", "exponential"], default="constant")
    g.add_argument("--decay-steps", type=int, default=10_000)
    g.add_argument("--entropy", type=float, default=0.0)
    g.add_argument("--penalty", type=float, default=1e-5, help="β of the parameter-change penalty")
    g.add_argument("--adam", action="store_true", help="Adam on the ascent direction instead of plain SGD")
    g.add_argument("--critic-adam", action=argparse.BooleanOptionalAction, default=None,
                   help="Adam (or, with --no-critic-adam, SGD) for the critic only; default: as --adam")
    g.add_argument("--clip-norm", type=float, default=None)
    g.add_argument("--feedback", choices=["random", "readout"], default="random",
                   help="CT-RNN (RFLO): the output error through a fixed random B (feedback alignment) "
                        "or the readout's Wᵀ")
    g.add_argument("--natural-score", action=argparse.BooleanOptionalAction, default=False,
                   help="scale the actor's score ∂log π/∂(μ, s) by σ² per action dimension (the Gaussian's "
                        "natural gradient for μ); the actor lr then needs to be larger")
    for net in ("actor", "critic"):
        g.add_argument(f"--{net}-bound", type=float, default=None, metavar="KAPPA",
                       help=f"overshooting-bounded SGD for the {net}: step α/max(α·κ·max(|δ|,1)·‖e‖₁, 1) "
                            "(stream AC(λ)); default: off")


def add_ppo_arguments(parser: argparse.ArgumentParser):
    g = parser.add_argument_group("PPO baseline (--algo ppo; γ, λ (GAE), learning rates, entropy, penalty: above)")
    g.add_argument("--clip", type=float, default=0.2, help="ε of the clipped probability ratio")
    g.add_argument("--ppo-epochs", type=int, default=4, help="passes over each lap's rollout")
    g.add_argument("--chunk", type=int, default=32, help="truncated-BPTT length (steps)")
    g.add_argument("--minibatch", type=int, default=8, help="chunks per gradient step")
    g.add_argument("--max-grad-norm", type=float, default=0.5)


def ppo_config(args) -> PPOConfig:
    return PPOConfig(
        gamma=args.gamma, gae_lambda=args.lam, clip=args.clip, actor_lr=args.actor_lr, critic_lr=args.critic_lr,
        epochs=args.ppo_epochs, chunk=args.chunk, minibatch=args.minibatch, entropy=args.entropy,
        penalty=args.penalty, max_grad_norm=args.max_grad_norm,
    )


def agent_config(args) -> AgentConfig:
    return FinetuneConfig(
        gamma=args.gamma, lam=args.lam, actor_lr=args.actor_lr, critic_lr=args.critic_lr,
        warmup_steps=args.warmup_steps, delay_steps=args.delay_steps, decay=args.decay, decay_steps=args.decay_steps,
        entropy=args.entropy, penalty=args.penalty, adam=args.adam, critic_adam=args.critic_adam,
        clip_norm=args.clip_norm, feedback=args.feedback, natural_score=args.natural_score,
        actor_bound=args.actor_bound, critic_bound=args.critic_bound,
    ).agent_config()


def write_json(path: Path, data) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))


def add_task_arguments(parser: argparse.ArgumentParser, *, shift: bool = False):
    """--task and the environment settings of both tasks (each task reads its own group)."""
    parser.add_argument("--task", choices=sorted(TASKS), default="carracing")
    cr = parser.add_argument_group("CarRacing")
    cr.add_argument("--penalty-k", type=float, default=0.1, help="centreline penalty factor k")
    cr.add_argument("--lap-steps", type=int, default=1000, help="step limit of one lap (episode)")
    add_renderer_argument(cr)
    lt = parser.add_argument_group("LineTracking")
    lt.add_argument("--layout", choices=sorted(LAYOUTS), default="oval", help="line layout")
    lt.add_argument("--d-max", type=float, default=0.35, help="operator intervention distance (m)")
    lt.add_argument("--max-lap-steps", type=int, default=4000, help="a lap that takes longer is cut")
    lt.add_argument("--sun", action="store_true", help="sun: a bright drifting patch and brightness flicker")
    lt.add_argument("--event-frame-every", type=int, default=10, help="log every N-th event frame (0: none)")
    if shift:
        g = parser.add_argument_group("distribution shift")
        g.add_argument("--shift-delta", type=float, default=0.0,
                       help="steering offset δ_s (CarRacing: action units; LineTracking: rad); 0: no shift")
        g.add_argument("--shift-after", type=int, default=10_000, help="N_s: total steps before the shift")


def make_env(args, *, log: Path | None = None, run: dict | None = None):
    """The task's environment from `add_task_arguments`' values; LineTracking runs log to the MCAP file `log`."""
    delta, after = getattr(args, "shift_delta", 0.0), getattr(args, "shift_after", 0)
    if args.task == "carracing":
        return make_carracing(args.penalty_k, shift_delta=delta, shift_after_steps=after, max_episode_steps=args.lap_steps,
                              renderer=args.renderer)
    config = LineTrackingConfig(layout=args.layout, d_max=args.d_max, max_lap_steps=args.max_lap_steps,
                                sun=SunConfig(enabled=args.sun))
    env = make_linetracking(config, shift_rad=delta, shift_after_steps=after)
    if log is not None:
        env = McapRecorder(env, log, run or {}, event_frame_every=args.event_frame_every)
    return env
