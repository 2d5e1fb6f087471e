"""Output paths are defined once (rtrrl/outputs.py, through `Task.outputs`): dvc.yaml lists exactly the files the
stages write there; and what differs between the tasks is the `Task`'s, not a string branch elsewhere."""

import re
import shlex
from pathlib import Path

import yaml

from rtrrl.stages import EVALUATED
from rtrrl.tasks import DEFAULT_TASK, TASKS

ROOT = Path(__file__).resolve().parents[1]
ITEM = {"cell": "CELL", "seed": "SEED"}


def stage_files(task, stage: str, model: str, kind: str | None) -> dict[str, list[str]]:
    """The files stage.py's `run_stage` writes for (task, stage), as dvc.yaml's outs / metrics / plots."""
    out, cell, seed = task.outputs, ITEM["cell"], ITEM["seed"]
    if stage == "demos":
        return {"outs": [str(out.demos)]}
    if stage == "pretrain":
        return {"outs": [str(out.checkpoint(cell, seed))], "plots": [str(out.metrics("pretrain", cell, seed))]}
    if stage == "evaluate":
        folder = f"eval_{model}"
        files = ([out.run(folder, cell, seed, ".npz")]
                 + ([out.run(folder, cell, seed, ".mcap")] if task.logs_mcap else []))
        return {"outs": [str(f) for f in files], "metrics": [str(out.metrics(folder, cell, seed))]}
    stage = kind or stage
    return {"outs": [str(out.run(stage, cell, seed))], "metrics": [str(out.metrics(stage, cell, seed))]}


def listed(entries) -> list[str]:
    return [next(iter(e)) if isinstance(e, dict) else e for e in entries or []]


def expand(text: str, kind: str | None) -> str:
    for name, value in {**ITEM, "kind": kind}.items():
        text = text.replace(f"${{item.{name}}}", str(value))
    return text


def test_dvc_yaml_lists_the_files_the_stages_write():
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    seen = set()
    for name, stage in stages.items():
        argv = shlex.split(stage["cmd"])
        if argv[1] != "experiments/stage.py":
            continue
        args = argv[2:]
        task = TASKS[args[args.index("--task") + 1]] if "--task" in args else TASKS[DEFAULT_TASK]
        words = [a for i, a in enumerate(args) if not a.startswith("--") and not args[i - 1].startswith("--")]
        model = args[args.index("--model") + 1] if "--model" in args else "pretrained"
        assert model in EVALUATED
        for kind in stage.get("matrix", {}).get("kind", [None]):
            stage_name = expand(words[0], kind)
            assert stage_name in task.stages, name
            expected = stage_files(task, stage_name, model, kind)
            for field in ("outs", "metrics", "plots"):
                assert [expand(f, kind) for f in listed(stage.get(field))] == expected.get(field, []), (name, field)
            seen.add((task.name, stage_name, model))
    assert {(t, s) for t, s, _ in seen} == {(t.name, s) for t in TASKS.values() for s in t.stages}


def test_no_task_branch_outside_the_task_record():
    branch = re.compile(r"""task(\.name)?\s*[!=]=|[!=]=\s*["'](carracing|linetracking)["']"""
                        r"""|if .*["'](carracing|linetracking)["']""")
    offenders = []
    for folder in ("rtrrl", "experiments", "sweeps", "reports"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            if rel == "rtrrl/tasks.py" or rel.startswith("rtrrl/envs/"):
                continue
            offenders += [f"{rel}:{i}: {line.strip()}" for i, line in enumerate(path.read_text().splitlines(), 1)
                          if branch.search(line)]
    assert offenders == []
