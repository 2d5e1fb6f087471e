"""Command-line pieces shared by the experiment entry points."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rtrrl.agent import AgentConfig
from rtrrl.config import FinetuneConfig


def add_agent_arguments(parser: argparse.ArgumentParser):
    g = parser.add_argument_group("RTRRL (defaults: the paper's table)")
    g.add_argument("--gamma", type=float, default=0.99)
    g.add_argument("--lambda", dest="lam", type=float, default=0.95, help="λ for actor and critic")
    g.add_argument("--actor-lr", type=float, default=1e-6)
    g.add_argument("--critic-lr", type=float, default=1e-5)
    g.add_argument("--warmup-steps", type=int, default=0, help="linear actor-lr warmup from 0")
    g.add_argument("--decay", choices=["constant", "linear", "cosine", "exponential"], default="constant")
    g.add_argument("--decay-steps", type=int, default=10_000)
    g.add_argument("--entropy", type=float, default=0.0)
    g.add_argument("--penalty", type=float, default=1e-5, help="β of the parameter-change penalty")
    g.add_argument("--adam", action="store_true", help="Adam on the ascent direction instead of plain SGD")
    g.add_argument("--clip-norm", type=float, default=None)


def agent_config(args) -> AgentConfig:
    return FinetuneConfig(
        gamma=args.gamma, lam=args.lam, actor_lr=args.actor_lr, critic_lr=args.critic_lr,
        warmup_steps=args.warmup_steps, decay=args.decay, decay_steps=args.decay_steps, entropy=args.entropy,
        penalty=args.penalty, adam=args.adam, clip_norm=args.clip_norm,
    ).agent_config()


def write_json(path: Path, data) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))
