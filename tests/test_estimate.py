"""experiments/estimate.py and experiments/repro.py's members agree with dvc.yaml: the same stages per cell list,
the same members (one task's stages of one cell and seed), the longest first."""

import subprocess
import sys
from collections import Counter
from pathlib import Path

from experiments.estimate import kind_of, member_of, pipeline_members, pipeline_stages, seconds
from experiments.repro import members
from rtrrl.config import load_params

ROOT = Path(__file__).resolve().parents[1]


def dvc_stages() -> list[str]:
    dvc = Path(sys.executable).with_name("dvc")
    return subprocess.run([str(dvc), "stage", "list", "--name-only"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.split()


def test_the_estimate_counts_the_stages_dvc_yaml_has():
    """Every stage of dvc.yaml on the paper profile, counted per kind as the estimate counts them: LineTracking
    fine-tunes the CT-RNN and the LrcSSM only and shifts the CT-RNN only, as the paper does."""
    p = load_params(ROOT / "params.yaml")
    counts = Counter(kind_of(name) for name in dvc_stages())
    assert counts == pipeline_stages(p)
    assert counts["lt_pretrain"] == 15 and counts["lt_finetune"] == counts["lt_evaluate_finetuned"] == 10
    assert counts["lt_shift@shift"] == counts["lt_shift@shift_sun"] == 5 and counts["finetune"] == 15


def test_members_are_one_tasks_stages_of_a_cell_and_seed():
    shared, matrix = members(["report", "pretrain@lru-0", "finetune@lru-0", "lt_pretrain@ctrnn-3",
                              "lt_shift@ctrnn-3-shift_sun"])
    assert shared == ["report"]
    assert matrix == {"lru-0": ["pretrain@lru-0", "finetune@lru-0"],
                      "lt-ctrnn-3": ["lt_pretrain@ctrnn-3", "lt_shift@ctrnn-3-shift_sun"]}
    p = load_params(ROOT / "params.yaml")
    _, matrix = members(dvc_stages())
    assert set(matrix) == pipeline_members(p) and len(matrix) == 30
    assert all(member_of(stage) == key for key, stages in matrix.items() for stage in stages)
    # a CarRacing member costs most (PPO and the shift), then LineTracking's shifted, fine-tuned, cloned only
    costs = [seconds(p, matrix[key]) for key in ("ctrnn-0", "lt-ctrnn-0", "lt-lrcssm-0", "lt-lru-0")]
    assert costs == sorted(costs, reverse=True) and len(set(costs)) == 4
