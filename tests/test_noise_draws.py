"""experiments/studies/noise_draws.py: D fine-tuning runs of one clone with other action noise, their weight changes
compared and averaged (rtrrl.perturb)."""

import json

import equinox as eqx
import jax
import numpy as np
import pytest

from experiments.studies import finetune_study, noise_draws
from rtrrl.checkpoint import load_model, save_model
from rtrrl.model import ModelSpec, build_network
from rtrrl.perturb import cosine, distance, flat_change, moved_by
from rtrrl.policy import action_scale
from rtrrl.tasks import TASKS


def test_a_flat_change_added_back_gives_the_changed_model_and_cosines_measure_its_direction():
    before = build_network("lru", 5, 8, 6, jax.random.PRNGKey(0), {})
    step = jax.tree.map(lambda x: 0.01 * jax.random.normal(jax.random.PRNGKey(1), x.shape, x.dtype),
                        eqx.filter(before, eqx.is_inexact_array))
    after = eqx.apply_updates(before, step)
    change = flat_change(before, after)
    back = moved_by(before, change)
    for x, y in zip(jax.tree.leaves(eqx.filter(back, eqx.is_inexact_array)),
                    jax.tree.leaves(eqx.filter(after, eqx.is_inexact_array)), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-7)
    assert np.linalg.norm(change) == pytest.approx(distance(before, after), rel=1e-5)
    assert cosine(change, 2 * change) == pytest.approx(1) and cosine(change, -change) == pytest.approx(-1)
    assert cosine(change, np.zeros_like(change)) == 0.0
    with pytest.raises(ValueError, match="a change of 3 numbers"):
        moved_by(before, np.zeros(3))


def test_draws_are_the_replicates_runs_their_changes_are_compared_and_their_mean_is_evaluated(tmp_path, capsys):
    task = TASKS["carracing"]
    spec = ModelSpec("lru", 4, action_scale(task.action_low, task.action_high), (96, 96, 3))
    save_model(tmp_path / "ckpt" / "lru_0.eqx", spec, spec.build(jax.random.PRNGKey(0)))
    common = ["--checkpoints", str(tmp_path / "ckpt"), "--jobs", "1", "--profile", "capped_shaped",
              "--set", "env.lap_steps=6", "--set", "env.eval_tracks=[10001]", "--set", "finetune.laps=2",
              "--set", "finetune.delay_steps=0", "--set", "finetune.actor_lr=1e-3", "--seeds", "0"]
    argv = ["--cell", "lru", "--draws", "2", "--out", str(tmp_path / "draws"), *common]
    noise_draws.main(argv)
    out = tmp_path / "draws"
    row = json.loads((out / "noise_draws.json").read_text())["clones"][0]
    # draw 1 is the replicate that finetune_study.py makes with --noise-seed-offset 100
    finetune_study.main(["--cells", "lru", "--out", str(tmp_path / "replicate"), "--noise-seed-offset", "100", *common])
    replicate = json.loads((tmp_path / "replicate" / "runs" / "lru_0.json").read_text())
    assert row["draws"][1] == [e["return"] for e in replicate["after"]]
    assert row["before"] == [e["return"] for e in replicate["before"]]
    assert row["draws"][0] != row["draws"][1]  # other noise, another result
    assert all(n > 0 for n in row["norms"]) and -1 <= row["cosines"]["0,1"] < 1
    _, clone, _ = load_model(tmp_path / "ckpt" / "lru_0.eqx")
    _, mean, _ = load_model(out / "runs" / "lru_0" / "mean.eqx")
    _, rescaled, _ = load_model(out / "runs" / "lru_0" / "mean_rescaled.eqx")
    assert distance(clone, mean) == pytest.approx(row["mean_norm"], rel=1e-4) and row["mean_norm"] < max(row["norms"])
    assert distance(clone, rescaled) == pytest.approx(np.mean(row["norms"]), rel=1e-4)
    table = (out / "noise_draws.md").read_text()
    assert table.splitlines()[2].startswith("| lru 0 |") and "Pooled over the clones" in table
    capsys.readouterr()
    noise_draws.main(argv)  # everything is on disk: read back, not run again
    assert json.loads((out / "noise_draws.json").read_text())["clones"][0] == row
    with pytest.raises(SystemExit, match="other settings"):
        noise_draws.main([*argv, "--set", "finetune.actor_lr=1e-4"])
    with pytest.raises(SystemExit):
        noise_draws.main([*argv, "--draws", "1"])
    save_model(tmp_path / "ckpt" / "lru_0.eqx", spec, spec.build(jax.random.PRNGKey(5)))  # another clone, same name
    with pytest.raises(SystemExit, match="clone.json fine-tuned another clone"):
        noise_draws.main(argv)
