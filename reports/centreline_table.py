"""The report's table of where CarRacing's centreline penalty comes from (`rtrrl.envs.centreline`): per cell and
evaluated model, the median over seeds × evaluation tracks of the car's offset on straights and in corners."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtrrl.envs.carracing import make_carracing, track_keypoints
from rtrrl.envs.centreline import corner_split

#: The evaluated models (`experiments/stage.py evaluate --model`) and their names in the table.
MODELS = (("pretrained", "pretrained"), ("finetuned", "RTRRL"), ("ppo", "PPO"))


def trajectories(section, model: str, cell: str, seed: int) -> Path:
    """The evaluation trajectories (.npz) of `model` for (cell, seed)."""
    return section.task.outputs.run(f"eval_{model}", cell, seed, ".npz")


def trajectory_files(section) -> list[Path]:
    """Every evaluation trajectory file that the table reads (those that are there)."""
    return [path for cell in section.cells for model, _ in MODELS for seed in section.seeds
            if (path := trajectories(section, model, cell, seed)).exists()]


def episode_splits(section, model: str, cell: str, keypoints) -> list[dict]:
    """`corner_split` of every evaluation episode of `model` for `cell` over the section's seeds;
    `keypoints(track seed)` gives the track's centreline."""
    splits = []
    for seed in section.seeds:
        metrics = section.metrics(f"eval_{model}", cell, seed)
        path = trajectories(section, model, cell, seed)
        if metrics is None or not path.exists():
            continue
        with np.load(path) as traces:
            for i, episode in enumerate(metrics["episodes"]):
                splits.append(corner_split(keypoints(episode["seed"]), traces[f"episode_{i}"][:, :2]))
    return splits


def centreline_lines(section) -> list[str]:
    """Markdown: the table, with the command that gives one evaluation's rows."""
    env, found = make_carracing(), {}

    def keypoints(track: int):
        if track not in found:
            env.reset(seed=track)
            found[track] = track_keypoints(env)
        return found[track]

    lines = ["Where the centreline penalty comes from: the signed offset ℓ from the centreline (> 0: left of the "
             "driving direction) at the nearest keypoint, on straights and in turns (a car that cuts corners has "
             "ℓ > 0 in left turns, ℓ < 0 in right turns); medians over seeds × evaluation tracks, mode "
             "(`python -m rtrrl.envs.centreline --eval EVAL.json --trajectories EVAL.npz` for one evaluation):", "",
             "| cell | model | mean \\|ℓ\\| | straights: mean ℓ (bias) | straights: mean \\|ℓ\\| | "
             "left turns: mean ℓ | right turns: mean ℓ |", "|---|---|---|---|---|---|---|"]
    fields = {"mean_abs_offset": "{:.2f}", "straight_offset": "{:+.2f}", "straight_abs_offset": "{:.2f}",
              "left_turn_offset": "{:+.2f}", "right_turn_offset": "{:+.2f}"}
    for cell in section.cells:
        for model, name in MODELS:
            if splits := episode_splits(section, model, cell, keypoints):
                values = [np.nanmedian([s[f] for s in splits]) if any(np.isfinite(s[f]) for s in splits)
                          else np.nan for f in fields]
                cells = [form.format(v) if np.isfinite(v) else "—" for form, v in zip(fields.values(), values)]
                lines.append(f"| {cell} | {name} | " + " | ".join(cells) + " |")
    env.close()
    return lines + ["", "—: no evaluation reached that part of a track (e.g. laps too short to reach a turn).", ""]
