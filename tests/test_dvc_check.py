"""`dvc repro` in a fresh clone checks params.yaml before any stage runs (stage check_params, which every stage
depends on): a typo stops it with one line, and every output stays in place; the first line says how long the
whole pipeline takes."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(cmd, cwd, env, ok=True):
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    detail = f"{cmd}: exit {result.returncode}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    assert (result.returncode == 0) == ok, detail
    return result


def test_a_params_typo_stops_dvc_repro_before_any_output_is_deleted(tmp_path):
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PYTHONPATH": str(clone)}
    env["PATH"] = f"{Path(sys.executable).parent}:{env['PATH']}"
    first = run(["dvc", "repro", "check_params"], clone, env).stdout
    assert "params.yaml (profile paper): the whole pipeline is 169 stages, ≈ 3.4 h one stage at a time" in first

    # the outputs of a finished member (stand-ins, committed as DVC outputs of their stages)
    outputs = {"data/carracing/demos/episode_000.npz": "demo", "checkpoints/pretrain/ctrnn_0.eqx": "clone",
               "metrics/pretrain/ctrnn_0.json": "[]", "runs/finetune/ctrnn_0/laps.jsonl": "{}\n",
               "metrics/finetune/ctrnn_0.json": "{}"}
    for name, text in outputs.items():
        (clone / name).parent.mkdir(parents=True, exist_ok=True)
        (clone / name).write_text(text)
    run(["dvc", "commit", "-f", "-q", "demos", "pretrain@ctrnn-0", "finetune@ctrnn-0"], clone, env)

    params = clone / "params.yaml"
    good = params.read_text()
    params.write_text(good.replace("\n  laps: 10\n", "\n  laps: two\n", 1))  # finetune.laps
    failed = run(["dvc", "repro", "finetune@ctrnn-0"], clone, env, ok=False)
    errors = [line for line in (failed.stdout + failed.stderr).splitlines() if line.startswith("error:")]
    assert errors == ["error: params.yaml: finetune.laps: expected int, got str 'two'"]
    assert "Traceback" not in failed.stdout + failed.stderr
    assert {name: (clone / name).read_text() for name in outputs} == outputs  # every output in place

    params.write_text(good)  # the typo fixed: the check passes again and the member is up to date as it was
    run(["dvc", "repro", "check_params"], clone, env)
    status = run(["dvc", "status", "demos", "pretrain@ctrnn-0", "finetune@ctrnn-0"], clone, env).stdout
    assert "up to date" in status, status
