"""How long the pipeline takes on a profile, said before it starts (`experiments/check.py`, `experiments/repro.py`, the
sweeps' missing-checkpoint message).

Each dvc.yaml stage of one (cell, seed) costs a fixed part (process start-up, JAX's compilation, DVC's
bookkeeping) and a part that grows with its work: frames of behaviour cloning, steps of fine-tuning and evaluation.
Both are measured: the work part on the paper profile (docs/pipeline.md, "How long the paper profile takes": the
median seconds of each stage's runs, 2 members side by side), the fixed part on the smoke profile (its `dvc repro`
in a fresh clone: 368 s wall for 30 stages, one at a time, on a 2-core machine), and the work part is scaled by the
settings that set its size. The result is an estimate for this kind of machine (±30 %), not a promise.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Iterable

from rtrrl.config import Params

#: Seconds outside a stage's own work (process start-up, imports, DVC hashing), from the smoke run.
OVERHEAD_S = 5.0


def _fine_tuning_steps(p: Params, laps: int) -> float:
    """CarRacing fine-tuning's steps, an evaluation step after each lap counted as half of a learning step."""
    evaluations = len(p.env.eval_tracks) if p.env.eval_every_lap else 0
    return laps * p.env.lap_steps * (1.0 + 0.5 * evaluations)


def shift_laps_driven(p: Params) -> int:
    """CarRacing's shift stage drives its laps after fine-tuning's, whose laps it copies where they end before the
    shift (`rtrrl.stages.continue_unshifted`)."""
    f, s = p.finetune.laps, p.shift
    copied = f if f <= s.laps and f * p.env.lap_steps <= s.after_steps else 0
    return s.laps - copied


_PAPER = Params()
#: stage → (fixed seconds, seconds on the paper profile, the size of its work in params).
STAGES = {
    # CarRacing's and LineTracking's stages as the paper profile's run measured them (2026-12-24, 715f22d / fc6aef2:
    # the median seconds of each stage's MLflow child runs, 2 jobs side by side, runs that diverged left out;
    # docs/pipeline.md, "How long the paper profile takes")
    "demos": (0.7, 7.3, lambda p: p.demos.episodes * p.demos.frames),
    "pretrain": (7.5, 201.0, lambda p: p.pretrain.epochs * p.demos.episodes * p.demos.frames),
    "evaluate_pretrained": (3.8, 11.9, lambda p: len(p.env.eval_tracks) * p.env.lap_steps),
    "finetune": (11.0, 140.0, lambda p: _fine_tuning_steps(p, p.finetune.laps)),
    "evaluate_finetuned": (3.7, 10.3, lambda p: len(p.env.eval_tracks) * p.env.lap_steps),
    # fine-tuning's laps before the shift are copied, not driven (`shift_laps_driven`)
    "shift": (7.0, 34.6, lambda p: shift_laps_driven(p) * p.env.lap_steps),
    "ppo": (22.0, 42.9, lambda p: p.finetune.laps * p.env.lap_steps),  # evaluated after its laps only
    "evaluate_ppo": (3.3, 10.8, lambda p: len(p.env.eval_tracks) * p.env.lap_steps),
    "lt_demos": (0.5, 13.8, lambda p: p.linetracking.sessions * p.linetracking.frames),
    "lt_pretrain": (12.0, 277.5, lambda p: p.pretrain.epochs * p.linetracking.sessions * p.linetracking.frames),
    "lt_evaluate_pretrained": (3.9, 6.5, lambda p: p.linetracking.eval_laps * p.linetracking.max_lap_steps),
    "lt_finetune": (10.4, 16.2, lambda p: p.linetracking.laps * p.linetracking.max_lap_steps),
    "lt_evaluate_finetuned": (3.8, 6.4, lambda p: p.linetracking.eval_laps * p.linetracking.max_lap_steps),
    "lt_shift@shift": (5.0, 18.7, lambda p: p.linetracking.shift_laps * p.linetracking.max_lap_steps),
    "lt_shift@shift_sun": (5.2, 20.0, lambda p: p.linetracking.shift_laps * p.linetracking.max_lap_steps),
    "report": (30.0, 60.0, lambda p: len(p.cells) * len(p.seeds) + len(p.linetracking.cells) * len(p.seeds)),
    "check_params": (2.0, 2.0, lambda p: 1),
}
#: Per dvc.yaml stage family, the params key of the cells it runs for (the matrix's `cell`).
STAGE_CELLS = {
    **{stage: "cells" for stage in ("pretrain", "evaluate_pretrained", "finetune", "evaluate_finetuned", "shift",
                                    "ppo", "evaluate_ppo")},
    "lt_pretrain": "linetracking.cells", "lt_evaluate_pretrained": "linetracking.cells",
    "lt_finetune": "linetracking.finetune_cells", "lt_evaluate_finetuned": "linetracking.finetune_cells",
    "lt_shift@shift": "linetracking.shift_cells", "lt_shift@shift_sun": "linetracking.shift_cells",
}


def stage_seconds(p: Params, stage: str) -> float:
    """The estimated wall seconds of one run of `stage` (a key of `STAGES`) under `p`, its overhead included."""
    fixed, paper, size = STAGES[stage]
    return OVERHEAD_S + fixed + (paper - fixed) * size(p) / size(_PAPER)


def kind_of(dvc_stage: str) -> str:
    """The `STAGES` key of a dvc.yaml stage name: `pretrain@lru-0` → pretrain, `lt_shift@lrcssm-0-shift_sun` →
    lt_shift@shift_sun."""
    name, _, item = dvc_stage.partition("@")
    return f"{name}@{item.rsplit('-', 1)[1]}" if name == "lt_shift" else name


def matrix_items(p: Params, stage: str) -> list[tuple[str, int]]:
    """The (cell, seed) items of `stage`'s dvc.yaml matrix (a `STAGE_CELLS` key) under `p`."""
    cells = functools.reduce(getattr, STAGE_CELLS[stage].split("."), p)
    return [(cell, seed) for cell in cells for seed in p.seeds]


def pipeline_stages(p: Params) -> Counter:
    """How many times each `STAGES` key runs in the whole pipeline of `p` (dvc.yaml's matrices)."""
    counts = Counter({"check_params": 1, "demos": 1, "lt_demos": 1, "report": 1})
    for stage in STAGE_CELLS:
        counts[stage] += len(matrix_items(p, stage))
    return counts


def seconds(p: Params, stages: Iterable[str] | Counter | None = None) -> float:
    """Estimated seconds of running `stages` (dvc.yaml names, or a `pipeline_stages` count; None: the whole pipeline)
    one at a time."""
    counts = pipeline_stages(p) if stages is None else stages
    if not isinstance(counts, Counter):
        counts = Counter(kind_of(name) for name in counts)
    return sum(n * stage_seconds(p, stage) for stage, n in counts.items())


#: experiments/repro.py's own cost: queueing a member's DVC experiment (one after another), and the final `dvc repro`
#: that restores the members from the run cache.
QUEUE_S, RESTORE_S = 25.0, 60.0


def with_jobs(p: Params, total: float, jobs: int, members: int | None = None) -> float:
    """The wall time of `total` seconds of stages with `jobs` members side by side (repro.py): the members and
    the queueing of each of the `members` (default: all of the pipeline's) share the cores; the demonstrations and
    the report do not."""
    if members is None:
        members = len(pipeline_members(p))
    serial = stage_seconds(p, "demos") + stage_seconds(p, "lt_demos") + stage_seconds(p, "report")
    return serial + (max(total - serial, 0.0) + QUEUE_S * members) / max(jobs, 1) + RESTORE_S


def member_of(dvc_stage: str) -> str | None:
    """The member (repro.py's unit of work: one task's stages of one cell and seed) of a dvc.yaml matrix stage:
    `finetune@lru-0` → lru-0, `lt_shift@ctrnn-0-shift_sun` → lt-ctrnn-0; None outside the matrices."""
    name, at, item = dvc_stage.partition("@")
    if not at:
        return None
    cell, seed = item.split("-")[:2]
    return f"{'lt-' if name.startswith('lt_') else ''}{cell}-{seed}"


def pipeline_members(p: Params) -> set[str]:
    """Every member of the whole pipeline of `p`."""
    return {member_of(f"{stage.split('@')[0]}@{cell}-{seed}") for stage in STAGE_CELLS
            for cell, seed in matrix_items(p, stage)}


def duration(s: float) -> str:
    """≈ 40 s, ≈ 6 min, ≈ 8.3 h."""
    if s < 90:
        return f"≈ {s:.0f} s"
    if s < 90 * 60:
        return f"≈ {s / 60:.0f} min"
    return f"≈ {s / 3600:.1f} h"


def pipeline_line(p: Params, label: str) -> str:
    """One line: the profile, the stages of its whole pipeline and how long they take, one at a time and on 2 cores,
    and, for a long one, the command of a run that finishes in minutes."""
    counts = pipeline_stages(p)
    total = seconds(p, counts)
    line = (f"{label}: the whole pipeline is {sum(counts.values())} stages, {duration(total)} one stage at a time "
            f"(dvc repro), {duration(with_jobs(p, total, 2))} with python experiments/repro.py --jobs 2 on 2 cores; "
            "stages already up to date are skipped")
    if total > 30 * 60:
        line += "; a run of minutes: python experiments/profile.py smoke && dvc repro"
    return line
