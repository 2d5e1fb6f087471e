"""experiments/studies/linetracking_finetune.py: a clone study's clones fine-tuned as the pipeline does it, evaluated
after like the clones (lap i paired with lap i), the shift's three numbers, resume."""

import json

import numpy as np
import pytest

from experiments.studies import linetracking_clones, linetracking_finetune
from tests.test_linetracking_clones import TINY

FINETUNE = ["--set", "linetracking.laps=2", "--set", "linetracking.shift_laps=2",
            "--set", "linetracking.shift_after_steps=60"]


def test_the_clones_are_fine_tuned_evaluated_after_and_the_shift_table_is_the_papers(tmp_path, capsys):
    clones = tmp_path / "clones"
    linetracking_clones.main(["--cells", "lrcssm", "--seeds", "0", "--jobs", "1", "--out", str(clones), *TINY])
    out = tmp_path / "finetune"
    argv = ["--clones", str(clones), "--cells", "lrcssm", "--seeds", "0", "--jobs", "1", "--out", str(out),
            *TINY, *FINETUNE]
    linetracking_finetune.main(argv)
    run = json.loads((out / "runs" / "lrcssm_0.json").read_text())
    assert [lap["steps"] for lap in run["laps"]] == [60, 60]  # two fine-tuning laps of at most 60 steps
    assert [e["steps"] for e in run["episodes"]] == [60, 60]  # the clone study's evaluation, after
    assert sum(lap["reward"] for lap in run["after"]) == pytest.approx(sum(e["return"] for e in run["episodes"]),
                                                                      rel=1e-4)
    clone = json.loads((clones / "runs" / "lrcssm_0.json").read_text())
    summary = json.loads((out / "linetracking_finetune.json").read_text())["lrcssm"]
    deltas = [a["reward"] - b["reward"] for b, a in zip(clone["laps"], run["after"], strict=False)]
    assert summary["pairs"] == len(deltas) and summary["paired_delta"] == pytest.approx(np.median(deltas))
    assert summary["median_curve"] == pytest.approx([lap["return"] for lap in run["laps"]])
    assert (out / "linetracking_finetune.png").exists()
    capsys.readouterr()
    linetracking_finetune.main(argv)  # finished: nothing runs again
    assert "(0 runs, 1 jobs)" in capsys.readouterr().out

    shift = tmp_path / "shift"
    linetracking_finetune.main([str(shift) if a == str(out) else a for a in argv] + ["--stage", "shift"])
    laps = json.loads((shift / "runs" / "lrcssm_0.json").read_text())["laps"]
    assert [lap["steering_shifted"] for lap in laps] == [0, 60]  # lap 0 before the shift, lap 1 fully shifted
    row = json.loads((shift / "linetracking_finetune.json").read_text())["lrcssm"]
    assert row["initial"] == laps[0]["return"] and row["first"] == row["best"] == laps[1]["return"]
    assert "after" not in json.loads((shift / "runs" / "lrcssm_0.json").read_text())

    diverging = tmp_path / "diverging"  # rates at which the critic overflows in the first lap
    linetracking_finetune.main([str(diverging) if a == str(out) else a for a in argv]
                               + ["--set", "finetune.critic_lr=1e12", "--set", "finetune.actor_lr=1e12"])
    assert "diverged" in json.loads((diverging / "runs" / "lrcssm_0.json").read_text())
    assert "| 0 (1 diverged) |" in (diverging / "linetracking_finetune.md").read_text()


def test_linetracking_adam_not_finetune_adam_picks_its_optimiser(tmp_path):
    """LineTracking's RTRRL steps with Adam or plain SGD as `linetracking.adam` says, whatever `finetune.adam`."""
    clones = tmp_path / "clones"
    linetracking_clones.main(["--cells", "lrcssm", "--seeds", "0", "--jobs", "1", "--out", str(clones), *TINY])

    def laps(name: str, *sets: str) -> list[float]:
        out = tmp_path / name
        linetracking_finetune.main(["--clones", str(clones), "--cells", "lrcssm", "--seeds", "0", "--jobs", "1",
                                    "--out", str(out), *TINY, *FINETUNE,
                                    *[a for s in sets for a in ("--set", s)]])
        return [lap["return"] for lap in json.loads((out / "runs" / "lrcssm_0.json").read_text())["laps"]]

    adam = laps("adam", "linetracking.adam=true", "finetune.adam=false")
    assert laps("adam-too", "linetracking.adam=true", "finetune.adam=true") == adam
    assert laps("sgd", "linetracking.adam=false", "finetune.adam=true") != adam
