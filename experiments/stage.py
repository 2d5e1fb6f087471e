"""Run one pipeline stage from params.yaml (what `dvc repro` calls), and track it in MLflow.

    python experiments/stage.py demos
    python experiments/stage.py pretrain --cell lru --seed 0
    python experiments/stage.py evaluate --model pretrained --cell lru --seed 0
    python experiments/stage.py finetune --cell lru --seed 0
    python experiments/stage.py evaluate --model finetuned --cell lru --seed 0
    python experiments/stage.py shift --cell lru --seed 0
    python experiments/stage.py ppo --cell lru --seed 0                 # the PPO baseline (CarRacing)
    python experiments/stage.py evaluate --model ppo --cell lru --seed 0
    python experiments/stage.py --task linetracking demos | pretrain | evaluate | finetune | shift | shift_sun ...

params.yaml is validated first (an unknown key, a wrong type or an out-of-range value stops the stage with
a message naming the key and the file). Each stage calls the matching command in experiments/ and logs a
child run per (cell, seed) under the stage's parent run; the group of a run is the hash of params.yaml.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

import demos as demos_cmd
import evaluate as evaluate_cmd
import finetune as finetune_cmd
import pretrain as pretrain_cmd

from rtrrl.config import ConfigError, flatten, load_params, params_to_dict
from rtrrl.runtime import enable_compilation_cache
from rtrrl.tracking import child_run

PATHS = {
    "carracing": {
        "demos": "data/carracing/demos",
        "pretrain": "checkpoints/pretrain/{cell}_{seed}.eqx",
        "pretrain_metrics": "metrics/pretrain/{cell}_{seed}.json",
        "eval": "metrics/eval_{model}/{cell}_{seed}.json",
        "eval_traj": "runs/eval_{model}/{cell}_{seed}.npz",
        "finetune": "runs/{stage}/{cell}_{seed}",
        "finetune_metrics": "metrics/{stage}/{cell}_{seed}.json",
    },
    "linetracking": {
        "demos": "data/linetracking/demos",
        "pretrain": "checkpoints/linetracking/pretrain/{cell}_{seed}.eqx",
        "pretrain_metrics": "metrics/linetracking/pretrain/{cell}_{seed}.json",
        "eval": "metrics/linetracking/eval_{model}/{cell}_{seed}.json",
        "eval_traj": "runs/linetracking/eval_{model}/{cell}_{seed}.npz",
        "eval_log": "runs/linetracking/eval_{model}/{cell}_{seed}.mcap",
        "finetune": "runs/linetracking/{stage}/{cell}_{seed}",
        "finetune_metrics": "metrics/linetracking/{stage}/{cell}_{seed}.json",
    },
}
STAGES = {"carracing": ["demos", "pretrain", "evaluate", "finetune", "shift", "ppo"],
          "linetracking": ["demos", "pretrain", "evaluate", "finetune", "shift", "shift_sun"]}


def path(task: str, name: str, **fields) -> Path:
    return Path(PATHS[task][name].format(**fields))


def group_of(params_file: Path) -> str:
    return hashlib.sha256(params_file.read_bytes()).hexdigest()[:12]


def env_argv(p, task: str) -> list[str]:
    if task == "carracing":
        return ["--task", task, "--penalty-k", str(p.env.penalty_k), "--lap-steps", str(p.env.lap_steps),
                "--renderer", p.env.renderer]
    lt = p.linetracking
    return ["--task", task, "--layout", lt.layout, "--d-max", str(lt.d_max), "--max-lap-steps", str(lt.max_lap_steps),
            "--event-frame-every", str(lt.event_frame_every)]


def agent_argv(f) -> list[str]:
    argv = ["--gamma", str(f.gamma), "--lambda", str(f.lam), "--actor-lr", str(f.actor_lr), "--critic-lr", str(f.critic_lr),
            "--warmup-steps", str(f.warmup_steps), "--delay-steps", str(f.delay_steps), "--decay", f.decay,
            "--decay-steps", str(f.decay_steps), "--entropy", str(f.entropy), "--penalty", str(f.penalty),
            "--feedback", f.feedback, "--natural-score" if f.natural_score else "--no-natural-score"]
    if f.adam:
        argv.append("--adam")
    if f.critic_adam is not None:
        argv.append("--critic-adam" if f.critic_adam else "--no-critic-adam")
    for flag, value in (("--clip-norm", f.clip_norm), ("--actor-bound", f.actor_bound), ("--critic-bound", f.critic_bound)):
        if value is not None:
            argv += [flag, str(value)]
    return argv


def finetune_argv(p, cell, seed, stage, task: str = "carracing") -> list[str]:
    line = task == "linetracking"
    laps = (p.linetracking.shift_laps if stage != "finetune" else p.linetracking.laps) if line else \
        (p.shift.laps if stage == "shift" else p.finetune.laps)
    argv = [
        "--checkpoint", str(path(task, "pretrain", cell=cell, seed=seed)),
        "--out", str(path(task, "finetune", stage=stage, cell=cell, seed=seed)), "--laps", str(laps), "--seed", str(seed),
        "--summary", str(path(task, "finetune_metrics", stage=stage, cell=cell, seed=seed)),
        *env_argv(p, task), *agent_argv(p.finetune),
    ]
    if not line:
        argv += ["--track-seed", str(p.env.finetune_track)]
    if stage in ("shift", "shift_sun"):
        delta, after = (p.linetracking.shift_rad, p.linetracking.shift_after_steps) if line else \
            (p.shift.delta, p.shift.after_steps)
        argv += ["--shift-delta", str(delta), "--shift-after", str(after)]
    if stage == "shift_sun":
        argv.append("--sun")
    if stage == "ppo":
        q = p.ppo
        argv += ["--algo", "ppo", "--clip", str(q.clip), "--ppo-epochs", str(q.epochs), "--chunk", str(q.chunk),
                 "--minibatch", str(q.minibatch), "--max-grad-norm", str(q.max_grad_norm)]
    return argv


def demos_argv(p, task: str) -> list[str]:
    out = str(path(task, "demos"))
    if task == "carracing":
        return ["--out", out, "--episodes", str(p.demos.episodes), "--frames", str(p.demos.frames),
                "--seed", str(p.demos.driver_seed), "--renderer", p.env.renderer]
    lt = p.linetracking
    return ["--task", task, "--out", out, "--episodes", str(lt.sessions), "--frames", str(lt.frames),
            "--seed", str(p.demos.driver_seed), "--styles", *lt.styles, "--layouts", *lt.demo_layouts,
            "--event-frame-every", str(lt.event_frame_every)]


def evaluate_argv(p, task: str, model: str, cell: str, seed: int) -> list[str]:
    stage = {"finetuned": "finetune", "ppo": "ppo"}.get(model)
    ckpt = path(task, "pretrain", cell=cell, seed=seed) if stage is None else \
        path(task, "finetune", stage=stage, cell=cell, seed=seed) / "actor.eqx"
    argv = ["--checkpoint", str(ckpt), "--out", str(path(task, "eval", model=model, cell=cell, seed=seed)),
            "--trajectories", str(path(task, "eval_traj", model=model, cell=cell, seed=seed)), *env_argv(p, task)]
    if task == "carracing":
        return argv + ["--tracks", *map(str, p.env.eval_tracks)]
    return argv + ["--laps", str(p.linetracking.eval_laps), "--seed", str(seed),
                   "--log", str(path(task, "eval_log", model=model, cell=cell, seed=seed))]


def run_stage(args, p, group):
    task, cell, seed = args.task, args.cell, args.seed
    flat = flatten(params_to_dict(p))
    name = f"{cell}-seed{seed}" if cell else args.stage
    prefix = "" if task == "carracing" else "linetracking_"
    tags = {"cell": cell, "seed": seed, "task": task}
    if args.stage == "demos":
        with child_run(f"{prefix}demos", group, "demos", flat, {"task": task}) as run:
            demos_cmd.main(demos_argv(p, task))
            for row in json.loads((path(task, "demos") / "summary.json").read_text()):
                metrics = {"return": row["return"]} | ({"laps": row["laps"], "interventions": row["interventions"]}
                                                       if "laps" in row else {"frames": row["frames"]})
                run.log_metrics(metrics, step=row["episode"])
    elif args.stage == "pretrain":
        out, hist = path(task, "pretrain", cell=cell, seed=seed), path(task, "pretrain_metrics", cell=cell, seed=seed)
        with child_run(f"{prefix}pretrain", group, name, flat, tags) as run:
            m, t = p.model, p.pretrain
            pretrain_cmd.main([
                "--task", task, "--demos", str(path(task, "demos")), "--out", str(out), "--history", str(hist),
                "--seed", str(seed), "--cell", cell, "--hidden", str(m.hidden), "--latent", str(m.latent),
                "--ctrnn-rule", m.ctrnn_rule, "--epochs", str(t.epochs), "--lr", str(t.lr), "--seq-len", str(t.seq_len),
                "--batch-size", str(t.batch_size), "--rec-weight", str(t.rec_weight), "--val-fraction", str(t.val_fraction),
                "--shift", str(t.shift), "--keep-best" if t.keep_best else "--no-keep-best",
                "--censor", *t.censor,
                "--select-from", str(t.select_from), "--select-every", str(t.select_every),
                "--renderer", p.env.renderer,
            ])
            for row in json.loads(hist.read_text()):
                run.log_metrics({k: v for k, v in row.items() if k not in ("epoch", "best", "time")}, step=row["epoch"],
                                timestamp=row["time"])
            run.log_artifact(out, "checkpoint")
    elif args.stage == "evaluate":
        out = path(task, "eval", model=args.model, cell=cell, seed=seed)
        with child_run(f"{prefix}evaluate_{args.model}", group, name, flat, tags) as run:
            evaluate_cmd.main(evaluate_argv(p, task, args.model, cell, seed))
            result = json.loads(out.read_text())
            keys = ("return", "return_standard", "off_road_fraction", "interventions", "mean_distance")
            for i, row in enumerate(result["episodes"]):
                run.log_metrics({k: float(row[k]) for k in keys if k in row}, step=i)
            run.log_metrics({k: float(v) for k, v in result.items() if k.startswith(("median", "total", "interventions"))})
            if task == "linetracking":
                run.log_artifact(path(task, "eval_log", model=args.model, cell=cell, seed=seed), "mcap")
    else:  # finetune, shift, shift_sun, ppo
        folder = path(task, "finetune", stage=args.stage, cell=cell, seed=seed)
        with child_run(f"{prefix}{args.stage}", group, name, flat, tags) as run:
            finetune_cmd.main(finetune_argv(p, cell, seed, args.stage, task))
            summary = json.loads(path(task, "finetune_metrics", stage=args.stage, cell=cell, seed=seed).read_text())
            for lap in summary["laps"]:
                run.log_metrics({k: float(v) for k, v in lap.items() if k not in ("lap", "time")}, step=lap["lap"],
                                timestamp=lap["time"])
            run.log_artifact(folder / "laps.jsonl")
            for log in sorted(folder.glob("log*.mcap")):
                run.log_artifact(log, "mcap")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stage", choices=list(dict.fromkeys(STAGES["carracing"] + STAGES["linetracking"])),
                        help="shift_sun: LineTracking only; ppo: CarRacing only")
    parser.add_argument("--task", choices=sorted(PATHS), default="carracing")
    parser.add_argument("--cell")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--model", choices=["pretrained", "finetuned", "ppo"], default="pretrained",
                        help="ppo: the PPO baseline's fine-tuned actor (CarRacing)")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    args = parser.parse_args(argv)
    if args.stage not in STAGES[args.task]:
        parser.error(f"stage {args.stage} is not a {args.task} stage ({', '.join(STAGES[args.task])})")
    if args.stage != "demos" and (args.cell is None or args.seed is None):
        parser.error(f"stage {args.stage} needs --cell and --seed")
    try:
        p = load_params(args.params)
    except ConfigError as err:
        sys.exit(f"error: {err}")
    enable_compilation_cache(Path(os.environ.get("DVC_ROOT", ".")) / ".jax_cache")
    run_stage(args, p, group_of(args.params))


if __name__ == "__main__":
    main()
