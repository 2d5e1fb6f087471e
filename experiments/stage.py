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
a message naming the key and the file). Each stage calls its function in rtrrl/stages.py with the typed params,
writes the paths of `Task.outputs` (what dvc.yaml lists) and logs the returned results as a child run per
(cell, seed) under the stage's parent run; the group of a run is the hash of params.yaml.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
from pathlib import Path

from experiments.common import add_cores_flag, pin_unless_all_cores, run_command
from rtrrl.checkpoint import load_model, save_model
from rtrrl.config import ConfigError, flatten, load_params, params_to_dict
from rtrrl.runtime import enable_compilation_cache
from rtrrl.stages import EVALUATED, lap_algorithm, run_demos, run_evaluate, run_finetune, run_pretrain, write_json
from rtrrl.tasks import DEFAULT_TASK, TASKS, Task
from rtrrl.tracking import child_run
from rtrrl.train.lap_run import LapCheckpoints, RunDiverged, model_with


def group_of(params_file: Path) -> str:
    return hashlib.sha256(params_file.read_bytes()).hexdigest()[:12]


def log_rows(run, rows: list[dict], keys, index: str, skip=(), timestamp: str | None = None):
    """One MLflow step per row: its numeric `keys` (all but `skip` and `index` when None; lists such as a
    lap's `eval_returns` are not metrics), at step row[index]."""
    for row in rows:
        names = keys if keys is not None else [k for k in row if k not in (index, *skip)]
        run.log_metrics({k: float(row[k]) for k in names if k in row and not isinstance(row[k], (list, dict))},
                        step=row[index],
                        timestamp=row[timestamp] if timestamp else None)


def run_lap_stage(p, task: Task, cell: str, seed: int, stage: str, *, summary: Path,
                  continues: Path | None = None) -> dict:
    """The fine-tuning stage `stage` (`run_finetune`), where a run that diverges is a result of the recipe, not a
    failure of the pipeline: its summary holds the good laps and why it stopped ("diverged"), RUN/actor.eqx is the
    actor after the last good lap (none: the pretrained one), and the pipeline goes on to evaluate it."""
    try:
        return run_finetune(p, task, cell, seed, stage=stage, summary=summary, continues=continues)
    except RunDiverged as err:
        folder = task.outputs.run(stage, cell, seed)
        laps, _, buffers, _ = LapCheckpoints(folder).load()
        spec, model, _ = load_model(task.outputs.checkpoint(cell, seed))
        actor = lap_algorithm(p, task, stage).driver(spec, model, seed, buffers).actor
        save_model(folder / "actor.eqx", spec, model_with(model, actor),
                   {"stage": stage, "seed": seed, "laps": len(laps), "diverged": str(err)})
        result = {"laps": laps, "final_return": laps[-1]["return"] if laps else None, "diverged": str(err)}
        write_json(summary, result)
        print(f"warning: {stage} {cell} seed {seed}: {err}")
        return result


def run_stage(stage: str, task: Task, cell: str | None, seed: int | None, model: str, p, group: str):
    flat = flatten(params_to_dict(p))
    name = f"{cell}-{seed}" if cell else task.name  # the run is STAGE/NAME: finetune/lru-0, demos/carracing
    tags = {"cell": cell, "seed": seed, "task": task.name}
    out = task.outputs
    if stage == "demos":
        with child_run(f"{task.run_prefix}demos", group, name, flat, {"task": task.name}) as run:
            rows = run_demos(p, task)["episodes"]
            log_rows(run, rows, task.demo_metrics, "episode")
    elif stage == "pretrain":
        with child_run(f"{task.run_prefix}pretrain", group, name, flat, tags) as run:
            result = run_pretrain(p, task, cell, seed, history=out.metrics("pretrain", cell, seed))
            log_rows(run, result["history"], None, "epoch", skip=("best", "time"), timestamp="time")
            run.log_artifact(result["checkpoint"], "checkpoint")
    elif stage == "evaluate":
        log = out.run(f"eval_{model}", cell, seed, ".mcap") if task.logs_mcap else None
        with child_run(f"{task.run_prefix}evaluate_{model}", group, name, flat, tags) as run:
            summary = run_evaluate(p, task, cell, seed, model=model, log=log,
                                   trajectories=out.run(f"eval_{model}", cell, seed, ".npz"))
            for i, row in enumerate(summary["episodes"]):
                run.log_metrics({k: float(row[k]) for k in task.eval_metrics}, step=i)
            run.log_metrics({k: float(v) for k, v in summary.items()
                             if k.startswith(("median", "total", "interventions"))})
            if log is not None:
                run.log_artifact(log, "mcap")
    else:  # finetune, shift, shift_sun, ppo
        folder = out.run(stage, cell, seed)
        with child_run(f"{task.run_prefix}{stage}", group, name, flat, tags) as run:
            continues = out.run("finetune", cell, seed) if stage == "shift" and task.shift_continues else None
            result = run_lap_stage(p, task, cell, seed, stage, summary=out.metrics(stage, cell, seed),
                                   continues=continues)
            if "diverged" in result:
                run.set_tags({"diverged": result["diverged"]})
            log_rows(run, result["laps"], None, "lap", skip=("time",), timestamp="time")
            run.log_artifact(folder / "laps.jsonl")
            for log in sorted(folder.glob("log*.mcap")):
                run.log_artifact(log, "mcap")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    stages = list(dict.fromkeys(s for task in TASKS.values() for s in task.stages))
    parser.add_argument("stage", choices=stages, help="; ".join(f"{t.labels.title}: {', '.join(t.stages)}"
                                                             for t in TASKS.values()))
    parser.add_argument("--task", choices=sorted(TASKS), default=DEFAULT_TASK)
    parser.add_argument("--cell")
    parser.add_argument("--seed", type=int)
    parser.add_argument("--model", choices=list(EVALUATED), default="pretrained",
                        help="ppo: the PPO baseline's fine-tuned actor (CarRacing)")
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    add_cores_flag(parser)
    args = parser.parse_args(argv)
    task = TASKS[args.task]
    if args.stage not in task.stages:
        parser.error(f"stage {args.stage} is not a {args.task} stage ({', '.join(task.stages)})")
    if args.stage != "demos" and (args.cell is None or args.seed is None):
        parser.error(f"stage {args.stage} needs --cell and --seed")
    try:
        p = load_params(args.params)
    except ConfigError as err:
        sys.exit(f"error: {err}")
    enable_compilation_cache(Path(os.environ.get("DVC_ROOT", ".")) / ".jax_cache")
    pin_unless_all_cores(args)
    run_stage(args.stage, task, args.cell, args.seed, args.model, p, group_of(args.params))


if __name__ == "__main__":
    run_command(main)
