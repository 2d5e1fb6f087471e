"""experiments/studies/validate_rtrrl.py: the paper's patience read off a run, and a tiny study end to end (its
runs, its table and figure, and a rerun that resumes instead of running again)."""

import json

from experiments.studies.validate_rtrrl import best_under_patience, main


def test_the_patience_keeps_the_best_up_to_where_it_would_have_stopped():
    evals = [{"steps": 100 * (i + 1), "score": s} for i, s in enumerate([1, 3, 2, 2, 5, 4, 4, 4, 9])]
    assert best_under_patience(evals, patience=2) == (3, 400)  # two evaluations without a better one after 3
    assert best_under_patience(evals, patience=3) == (5, 800)
    assert best_under_patience(evals, patience=9) == (9, 900)  # never triggered: the whole run


def test_a_tiny_study_runs_resumes_and_tabulates(tmp_path):
    args = ["--out", str(tmp_path), "--tasks", "memorychain-4", "--cells", "lru", "--seeds", "0", "--jobs", "1",
            "--steps", "4000", "--eval-every", "2000", "--chunk", "1000", "--eval-steps", "50", "--hidden", "8"]
    main(args)
    run = json.loads((tmp_path / "runs" / "memorychain-4" / "lru_0.json").read_text())
    assert run["steps"] in (2000, 4000) and len(run["chunks"]) == run["steps"] // 1000
    assert not (tmp_path / "runs" / "memorychain-4" / "lru_0.npz").exists()  # the checkpoint goes with the result
    table = (tmp_path / "validate_rtrrl.md").read_text()
    assert "| MemoryChain-4 | lru |" in table and (tmp_path / "learning_curves.png").stat().st_size > 0
    main(args)  # everything is there: nothing runs again
    assert json.loads((tmp_path / "runs" / "memorychain-4" / "lru_0.json").read_text()) == run
    assert (tmp_path / "validate_rtrrl.md").read_text() == table
