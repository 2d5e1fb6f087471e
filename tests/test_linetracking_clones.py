"""experiments/studies/linetracking_clones.py: clones made and evaluated as the pipeline makes them, laps cut from
each evaluation's MCAP log, per-run files, resume, one setting."""

import json

import pytest

from experiments.studies import linetracking_clones
from rtrrl.logs.laps import segment_laps
from rtrrl.logs.reader import read_run_log

TINY = ["--set", "linetracking.sessions=1", "--set", "linetracking.frames=150", "--set", "linetracking.eval_laps=2",
        "--set", "linetracking.max_lap_steps=60", "--set", "pretrain.epochs=1", "--set", "pretrain.keep_best=false",
        "--set", "pretrain.seq_len=16", "--set", "model.hidden=8", "--set", "model.latent=8"]


def test_the_study_clones_evaluates_cuts_the_log_into_laps_resumes_and_refuses_other_settings(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["--cells", "lrcssm", "--seeds", "0", "--jobs", "1", "--out", str(out), *TINY]
    linetracking_clones.main(argv)
    run = json.loads((out / "runs" / "lrcssm_0.json").read_text())
    # two laps of at most 60 steps each from the start line: the log holds both, and its laps are the episodes
    assert [e["steps"] for e in run["episodes"]] == [60, 60]
    log_laps = segment_laps(read_run_log(out / "logs" / "lrcssm_0.mcap"))
    assert len(run["laps"]) == len(log_laps) >= 1
    assert sum(lap["reward"] for lap in run["laps"]) == pytest.approx(sum(e["return"] for e in run["episodes"]),
                                                                    rel=1e-4)
    assert sum(lap["interventions"] for lap in run["laps"]) == sum(e["interventions"] for e in run["episodes"])
    table = (out / "linetracking_clones.md").read_text()
    assert table.splitlines()[2].startswith("| lrcssm |") and "| 0 | " in table  # the cell's row, the demo session
    summary = json.loads((out / "linetracking_clones.json").read_text())["lrcssm"]
    assert summary["seeds"] == [0] and summary["epochs_kept"] == [0]

    mtime = (out / "runs" / "lrcssm_0.json").stat().st_mtime_ns
    linetracking_clones.main(argv)  # finished: nothing runs again
    assert (out / "runs" / "lrcssm_0.json").stat().st_mtime_ns == mtime
    assert "(0 runs, 1 jobs)" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="other settings"):
        linetracking_clones.main([*argv, "--set", "pretrain.lr=0.01"])
