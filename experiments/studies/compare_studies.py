"""Two fine-tuning studies on the same clones, episode by episode (a benchmark command, not a test).

    python experiments/studies/compare_studies.py reports/finetune_study/A reports/finetune_study/B

Study A and study B (folders of experiments/studies/finetune_study.py) evaluated the same clones on the same tracks
before fine-tuning. Per cell, over the (seed, track) episodes both finished: each study's paired change (the
median of after − before, and how many episodes rose), the median |after_A − after_B|, how many episodes B
ended higher than A, and in how many the two changes have the same sign. Run on two replicates of one recipe
(B made with `finetune_study.py --noise-seed-offset N`: other action noise, the same clone and track) it
measures the noise floor: what two draws of the same recipe disagree by. Run on two recipes it says whether
their difference is larger than that. The table is given at the studies' k and again, from the same episodes, at
the authors' effective k = 0.2. A second table says what changed in the driving: per cell and study, the
median over the episodes of after − before in speed, standard return, distance from the centreline and the
fraction of steps off the road.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from experiments.studies.study_folder import OURS_AND_AUTHORS, load_runs
from rtrrl.comparison import paired_change
from rtrrl.envs.carracing import rescored_return

AUTHORS_K = OURS_AND_AUTHORS[1]

CELLS = ("ctrnn", "lru", "lrcssm")


def episode_pairs(a: list[dict], b: list[dict]) -> list[tuple[float, float, float]]:
    """(before, after in A, after in B) per episode of the (cell, seed) runs both studies finished; the clone's
    evaluation must be the same in both, else they did not start from the same clones and tracks."""
    runs_b = {(r["cell"], r["seed"]): r for r in b if "after" in r}
    out = []
    for ra in (r for r in a if "after" in r):
        rb = runs_b.get((ra["cell"], ra["seed"]))
        if rb is None:
            continue
        before = [e["return"] for e in ra["before"]]
        if before != [e["return"] for e in rb["before"]]:
            raise SystemExit(f"{ra['cell']} seed {ra['seed']}: the clone's evaluation differs between the studies "
                             f"({before} and {[e['return'] for e in rb['before']]}): not the same clones or tracks")
        out += [(x, ea["return"], eb["return"]) for x, ea, eb in zip(before, ra["after"], rb["after"], strict=True)]
    return out


#: The evaluation's driving measures whose change the second table shows (`experiments/evaluate.py` per episode).
DRIVING = {"mean_speed": "speed", "return_standard": "standard return", "mean_centre_distance": "centreline distance",
           "off_road_fraction": "off road"}


def driving_changes(runs: list[dict]) -> dict[str, float]:
    """Median over the episodes of `runs` of after − before, per `DRIVING` measure."""
    episodes = [(eb, ea) for r in runs for eb, ea in zip(r["before"], r["after"], strict=True)]
    return {key: float(np.median([ea[key] - eb[key] for eb, ea in episodes])) for key in DRIVING}


def driving_lines(a: list[dict], b: list[dict], cells=CELLS) -> list[str]:
    """The second table: `driving_changes` of A and B per cell, over the (cell, seed) runs both finished."""
    lines = ["| cell | " + " | ".join(f"{name}: A, B" for name in DRIVING.values()) + " |",
             "|---|" + "---|" * len(DRIVING)]
    finished = lambda runs: {(r["cell"], r["seed"]) for r in runs if "after" in r}
    both = finished(a) & finished(b)
    for cell in cells:
        if not any(cell == c for c, _ in both):
            continue
        ca, cb = (driving_changes([r for r in runs if (r["cell"], r["seed"]) in both and r["cell"] == cell])
                  for runs in (a, b))
        lines.append(f"| {cell} | " + " | ".join(f"{ca[k]:+.3g}, {cb[k]:+.3g}" for k in DRIVING) + " |")
    return lines


def compare(a: list[dict], b: list[dict], cells=CELLS) -> tuple[dict, list[str]]:
    """Per cell (see the module's docstring); JSON and Markdown lines."""
    summary, lines = {}, ["| cell | episodes | A: paired Δ (rose) | B: paired Δ (rose) | "
                          "median \\|after A − after B\\| | B higher | same sign of change |",
                          "|---|---|---|---|---|---|---|"]
    for cell in cells:
        pairs = np.array(episode_pairs([r for r in a if r["cell"] == cell], [r for r in b if r["cell"] == cell]))
        if not len(pairs):
            continue
        before, after_a, after_b = pairs.T
        (da, ra), (db, rb) = paired_change(before, after_a), paired_change(before, after_b)
        gap = float(np.median(np.abs(after_a - after_b)))
        higher, same = int(np.sum(after_b > after_a)), int(np.sum((after_a > before) == (after_b > before)))
        summary[cell] = {"episodes": len(pairs), "a_paired": da, "a_rose": ra, "b_paired": db, "b_rose": rb,
                         "median_abs_gap": gap, "b_higher": higher, "same_sign": same}
        n = len(pairs)
        lines.append(f"| {cell} | {n} | {da:+.1f} ({ra} of {n}) | {db:+.1f} ({rb} of {n}) | {gap:.1f} | "
                     f"{higher} of {n} | {same} of {n} |")
    return summary, lines


def at_scale(runs: list[dict], k: float, k_other: float) -> list[dict]:
    """The runs with every evaluation episode's return (made at k) rescored to `k_other` (the same episodes)."""
    rescore = lambda e: {**e, "return": float(rescored_return(e["return_standard"], e["return"], k, k_other))}
    return [{**r, **{when: [rescore(e) for e in r[when]] for when in ("before", "after") if when in r}} for r in runs]


def study_k(folder: Path) -> float:
    """The penalty scale k a study's episodes were scored at (its settings.json)."""
    return float(json.loads((folder / "settings.json").read_text())["params"]["env"]["penalty_k"])


def finished_runs(folder: Path, seeds: list[int]) -> list[dict]:
    """The runs that `folder` holds (a study may have run only some cells)."""
    if not (runs := load_runs(folder, CELLS, seeds, finished_only=True)):
        raise SystemExit(f"{folder}: no fine-tuning runs (runs/CELL_SEED.json) of seeds {seeds}")
    return runs


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("a", type=Path, help="a finetune_study.py folder")
    parser.add_argument("b", type=Path, help="another, on the same clones and evaluation tracks")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, help="also write the comparison as JSON here")
    args = parser.parse_args(argv)
    runs = [finished_runs(folder, args.seeds) for folder in (args.a, args.b)]
    summary, lines = compare(*runs)
    print(f"A: {args.a}\nB: {args.b}\n")
    print("\n".join(lines))
    ks = {study_k(folder) for folder in (args.a, args.b)}
    if len(ks) == 1 and (k := ks.pop()) > 0 and AUTHORS_K != k:
        summary[f"at_k_{AUTHORS_K}"], lines = compare(*(at_scale(r, k, AUTHORS_K) for r in runs))
        print(f"\nThe same episodes at the authors' effective k = {AUTHORS_K}:\n")
        print("\n".join(lines))
    print("\nWhat changed in the driving (median over the episodes of after − before):\n")
    print("\n".join(driving_lines(*runs)))
    if args.out:
        args.out.write_text(json.dumps({"a": str(args.a), "b": str(args.b), **summary}, indent=1))


if __name__ == "__main__":
    main()
