"""A resumable study folder, shared by the clone study and the fine-tuning study: OUT/settings.json holds the
settings every run in it was made with, and OUT/runs/CELL_SEED.json each finished (cell, seed) run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rtrrl.envs.carracing import rescored_return

#: The CarRacing penalty scales k at which a study re-reads its episodes (the paper gives no k): ours, the authors'
#: effective one (their code counts k = 0.1 twice: `rtrrl.envs.carracing.CentrelinePenalty`'s double_count), and
#: smaller ones down to the standard reward.
PENALTY_SCALES = (0.1, 0.2, 0.05, 0.02, 0.0)
#: Ours and the authors' effective k: every table of a fine-tuning study shows both.
OURS_AND_AUTHORS = (0.1, 0.2)


def with_added_defaults(stored, now, defaults):
    """`stored` (nested dicts) with the keys only `now` has filled in where `now` holds their value in `defaults`:
    a setting added to the code after the study was made, at the value that keeps the old behaviour."""
    if not all(isinstance(d, dict) for d in (stored, now, defaults)):
        return stored
    filled = dict(stored)
    for key, value in now.items():
        if key in stored:
            filled[key] = with_added_defaults(stored[key], value, defaults.get(key))
        elif key in defaults and value == defaults[key]:
            filled[key] = value
    return filled


def check_resumable(out: Path, settings: dict, defaults: dict | None = None) -> None:
    """Runs in OUT resume only under the settings that made them; anything else is a new study. With `defaults`
    (the settings of the code's defaults), a setting the stored file lacks counts as its default."""
    path = out / "settings.json"
    if not path.exists():
        if (out / "runs").exists() or (out / "demos").exists():
            raise SystemExit(f"{out} holds runs or demos but no settings.json: they cannot be resumed safely; "
                             f"delete {out}/runs and {out}/demos or choose another --out")
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(settings, indent=1))
        return
    stored = with_added_defaults(json.loads(path.read_text()), settings, defaults or {})
    changed = [f"{k}: {stored.get(k)!r} there, {settings.get(k)!r} now" for k in sorted(set(stored) | set(settings))
               if stored.get(k) != settings.get(k)]
    if changed:
        raise SystemExit(f"{path} was made with other settings (" + "; ".join(changed)
                         + f"): choose another --out, or delete {out} to start this study again")


def check_clone(record: Path, checkpoint: Path) -> str:
    """The weights digest of `checkpoint` (`rtrrl.checkpoint.weights_digest`); exits naming both files if the
    finished run `record` (JSON with the digest of its clone, "clone") fine-tuned another clone. Runs recorded
    before digests were kept pass."""
    from rtrrl.checkpoint import weights_digest

    digest = weights_digest(checkpoint)
    stored = json.loads(record.read_text()).get("clone", digest) if record.exists() else digest
    if stored != digest:
        raise SystemExit(f"{record} fine-tuned another clone than {checkpoint} holds now (weights {stored} there, "
                         f"{digest} here): put that clone back, choose another --out, or delete {record}")
    return digest


def run_file(out: Path, cell: str, seed: int) -> Path:
    return out / "runs" / f"{cell}_{seed}.json"


def save_run(out: Path, row: dict) -> dict:
    """Write a finished run (a dict with "cell" and "seed"); returns it."""
    path = run_file(out, row["cell"], row["seed"])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(row, indent=1))
    return row


def todo(out: Path, cells: list[str], seeds: list[int]) -> list[tuple[str, int]]:
    """The (cell, seed) runs not finished yet."""
    return [(c, s) for c in cells for s in seeds if not run_file(out, c, s).exists()]


def load_runs(out: Path, cells: list[str], seeds: list[int], *, finished_only: bool = False) -> list[dict]:
    """The runs of cells × seeds (`finished_only`: those that `out` holds, for a study that ran only some)."""
    keys = [(c, s) for c in cells for s in seeds if not finished_only or run_file(out, c, s).exists()]
    return [json.loads(run_file(out, c, s).read_text()) for c, s in keys]


def quartiles(values) -> str:
    """'median [q1, q3]'."""
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    return f"{med:.1f} [{q1:.1f}, {q3:.1f}]"


def penalty_scales(k: float) -> tuple[float, ...]:
    """The study's own k first, then the other `PENALTY_SCALES`."""
    return (k, *(kk for kk in PENALTY_SCALES if kk != k))


def medians_at_scales(episodes: list[dict], k: float) -> dict[float, float]:
    """{k': median modified return of the episodes (rows with "return" at k and "return_standard") at k'} over
    `penalty_scales(k)`, from the same episodes (`rescored_return`)."""
    standard, modified = (np.array([e[key] for e in episodes]) for key in ("return_standard", "return"))
    return {kk: float(np.median(rescored_return(standard, modified, k, kk))) for kk in penalty_scales(k)}
