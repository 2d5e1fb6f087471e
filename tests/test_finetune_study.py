"""experiments/studies/finetune_study.py: clones fine-tuned and evaluated before/after, per-run files, resume, one
recipe."""

import dataclasses
import json
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np
import pytest
import yaml

from experiments.studies import finetune_study
from rtrrl.checkpoint import save_model
from rtrrl.model import ModelSpec
from rtrrl.policy import action_scale
from rtrrl.recovery import recovered, shift_milestones
from rtrrl.tasks import TASKS

ROOT = Path(__file__).resolve().parents[1]


def test_the_study_fine_tunes_every_clone_writes_its_table_resumes_and_refuses_another_recipe_or_clone(tmp_path,
                                                                                                        capsys):
    task = TASKS["carracing"]
    spec = ModelSpec("lru", 4, action_scale(task.action_low, task.action_high), (96, 96, 3))
    for seed in (0, 1):
        save_model(tmp_path / "ckpt" / f"lru_{seed}.eqx", spec, spec.build(jax.random.PRNGKey(seed)))
    argv = ["--cells", "lru", "--checkpoints", str(tmp_path / "ckpt"), "--out", str(tmp_path / "out"),
            "--jobs", "1", "--profile", "capped_shaped", "--set", "env.lap_steps=6", "--set", "env.eval_tracks=[10001]",
            "--set", "finetune.laps=2", "--set", "finetune.delay_steps=0"]
    finetune_study.main([*argv, "--seeds", "0"])
    first = json.loads((tmp_path / "out" / "runs" / "lru_0.json").read_text())
    assert "eval_returns" not in first["laps"][0]  # the study evaluates after the laps, unless asked
    capsys.readouterr()
    finetune_study.main([*argv, "--seeds", "0", "1"])  # resumes: only the seed not run yet
    assert "(1 runs, 1 jobs)" in capsys.readouterr().out
    runs = {s: json.loads((tmp_path / "out" / "runs" / f"lru_{s}.json").read_text()) for s in (0, 1)}
    assert runs[0] == first
    for run in runs.values():
        assert len(run["before"]) == len(run["after"]) == 1 and [lap["lap"] for lap in run["laps"]] == [0, 1]
        assert run["before"][0]["steps"] == 6 and run["laps"][-1]["mean_param_distance"] > 0  # the actor moved
    table = (tmp_path / "out" / "finetune_study.md").read_text()
    assert table.splitlines()[2].startswith("| lru |") and "of 2" in table and "787.8 ± 58.9" in table
    assert "| lru | 0.2 |" in table and "| the scripted expert | 0.2 |" in table and "| — |" in table
    drivers = json.loads((tmp_path / "out" / "scripted_drivers.json").read_text())
    assert [r["frames"] for r in drivers["expert"]] == [6]  # one lap_steps episode per evaluation track
    assert plt.imread(tmp_path / "out" / "finetune_study.png").shape[:2] == (418, 1210)  # boxes and laps
    settings = json.loads((tmp_path / "out" / "settings.json").read_text())
    assert settings["params"]["finetune"]["sigma_max"] == 0.1 and settings["params"]["env"]["eval_every_lap"] is False
    with pytest.raises(SystemExit, match="other settings"):
        finetune_study.main([*argv, "--seeds", "0", "--set", "finetune.actor_lr=1e-3"])
    with pytest.raises(SystemExit, match="other settings"):
        finetune_study.main([*argv, "--seeds", "0", "--noise-seed-offset", "7"])
    replicate = [*argv[:5], str(tmp_path / "replicate"), *argv[6:], "--seeds", "0", "--noise-seed-offset", "7",
                 "--eval-every-lap"]
    finetune_study.main(replicate)  # the same clone on the same track, other action noise, every lap evaluated
    again = json.loads((tmp_path / "replicate" / "runs" / "lru_0.json").read_text())
    assert again["before"] == first["before"] and again["laps"][0]["return"] != first["laps"][0]["return"]
    last = again["laps"][-1]
    assert last["eval_returns"] == [e["return"] for e in again["after"]]  # lap 10's evaluation is the one after
    assert last["eval_return_standard"] == [e["return_standard"] for e in again["after"]]
    assert "| — |" not in (tmp_path / "replicate" / "finetune_study.md").read_text()
    assert json.loads((tmp_path / "replicate" / "settings.json").read_text())["noise_seed_offset"] == 7
    with pytest.raises(SystemExit):
        finetune_study.main([*argv[:2], "--checkpoints", str(tmp_path / "nowhere"), *argv[4:], "--seeds", "0"])
    assert "missing lru_0.eqx" in capsys.readouterr().err
    save_model(tmp_path / "ckpt" / "lru_0.eqx", spec, spec.build(jax.random.PRNGKey(5)))  # another clone, same name
    with pytest.raises(SystemExit, match="lru_0.json fine-tuned another clone"):
        finetune_study.main([*argv, "--seeds", "0", "1"])


def test_shift_milestones_skip_the_lap_in_which_the_shift_began():
    laps = [{"return": r, "steps": 10, "steering_shifted": s} for r, s in
            [(300, 0), (400, 0), (100, 4), (-50, 10), (350, 10), (200, 10)]]
    assert shift_milestones(laps) == {"initial": 400, "first_after_shift": -50, "best_after_shift": 350}
    assert recovered(400, 360) and not recovered(400, 350) and recovered(-100, -110) and not recovered(-100, -111)
    assert shift_milestones(laps[:3]) is None  # no fully shifted lap


def test_the_shift_study_evaluates_the_clone_with_and_without_the_shift_and_tables_the_recovery(tmp_path, capsys):
    task = TASKS["carracing"]
    spec = ModelSpec("lru", 4, action_scale(task.action_low, task.action_high), (96, 96, 3))
    save_model(tmp_path / "ckpt" / "lru_0.eqx", spec, spec.build(jax.random.PRNGKey(0)))
    argv = ["--cells", "lru", "--seeds", "0", "--checkpoints", str(tmp_path / "ckpt"), "--out", str(tmp_path / "out"),
            "--jobs", "1", "--profile", "capped_shaped", "--set", "env.lap_steps=6", "--set", "env.eval_tracks=[10001]",
            "--set", "shift.laps=3", "--set", "shift.after_steps=6", "--set", "finetune.delay_steps=0"]
    finetune_study.main([*argv, "--shift"])
    run = json.loads((tmp_path / "out" / "runs" / "lru_0.json").read_text())
    assert [lap["steering_shifted"] for lap in run["laps"]] == [0, 6, 6]  # lap 0 as cloned, laps 1–2 shifted
    assert len(run["before"]) == len(run["before_shifted"]) == len(run["after"]) == 1
    table = (tmp_path / "out" / "finetune_study.md").read_text()
    assert table.splitlines()[2].startswith("| lru |") and "of 1" in table and "-290.5 ± 433.2" in table
    # fine-tuned vs clone, both shifted
    shifted = json.loads((tmp_path / "out" / "finetune_study.json").read_text())["lru"]
    assert shifted["delta_paired_shifted"] == pytest.approx(run["after"][0]["return"]
                                                            - run["before_shifted"][0]["return"])
    assert plt.imread(tmp_path / "out" / "finetune_study.png").shape[:2] == (418, 1210)
    with pytest.raises(SystemExit, match="other settings"):  # a shift study is not resumed as a plain one
        finetune_study.main(argv)
    with pytest.raises(SystemExit):
        finetune_study.main([*argv, "--shift", "--algo", "ppo"])
    assert "leave out --algo" in capsys.readouterr().err


def test_an_evaluation_under_the_shift_adds_delta_to_every_steering_action(tmp_path):
    from rtrrl.config import load_params
    from rtrrl.stages import run_evaluate

    task = TASKS["carracing"]
    spec = ModelSpec("lru", 4, action_scale(task.action_low, task.action_high), (96, 96, 3))
    save_model(tmp_path / "lru_0.eqx", spec, spec.build(jax.random.PRNGKey(0)))
    params = load_params(Path(__file__).resolve().parents[1] / "params.yaml")
    params = dataclasses.replace(params, env=dataclasses.replace(params.env, lap_steps=4, eval_tracks=[10001]))
    steer = {}
    for name, shift in (("plain", None), ("shifted", (0.2, 0))):
        run_evaluate(params, task, "lru", 0, checkpoint=tmp_path / "lru_0.eqx", out=tmp_path / f"{name}.json",
                     trajectories=tmp_path / f"{name}.npz", shift=shift)
        steer[name] = np.load(tmp_path / f"{name}.npz")["episode_0"][:, 4]
    assert abs(steer["plain"][0]) < 0.5  # room for the offset inside the box
    np.testing.assert_allclose(steer["shifted"][0] - steer["plain"][0], 0.2, atol=1e-5)  # same state, same mode


def test_a_diverged_run_is_counted_not_averaged():
    episode = {"return": 100.0, "mean_speed": 40.0}
    runs = [{"cell": "lru", "seed": 0, "before": [episode], "after": [{**episode, "return": 300.0}]},
            {"cell": "lru", "seed": 1, "before": [{**episode, "return": -500.0}], "diverged": "lap 0 diverged (…)"}]
    summary, table = finetune_study.summarise(runs, ["lru"], "rtrrl")
    assert summary["lru"]["median_before"] == 100.0 and summary["lru"]["median_after"] == 300.0
    assert summary["lru"]["seeds_diverged"] == [1] and "1 of 1 (1 diverged)" in table
    _, table = finetune_study.summarise(runs[1:], ["lru"], "rtrrl")
    assert "| lru | -500.0 [-500.0, -500.0] | every run diverged | | | 0 of 0 (1 diverged) |" in table


def test_the_paired_change_compares_each_episode_with_the_same_clone_on_the_same_track():
    """Clone 0 drives well on one track and badly on the other; both rise by 10. Clone 1 falls by 30 on each. The
    Δ of the two medians (50 → 20) mixes clones; the paired Δ is the median of +10, +10, −30, −30 over the
    episodes, and two of the four rose."""
    ep = lambda ret: {"return": ret, "mean_speed": 40.0}
    runs = [{"cell": "lru", "seed": 0, "before": [ep(900.0), ep(-900.0)], "after": [ep(910.0), ep(-890.0)]},
            {"cell": "lru", "seed": 1, "before": [ep(100.0), ep(0.0)], "after": [ep(70.0), ep(-30.0)]}]
    summary, table = finetune_study.summarise(runs, ["lru"], "rtrrl")
    assert summary["lru"]["delta_paired_median"] == -10.0 and summary["lru"]["episodes_improved"] == 2
    assert "| -10.0 (2 of 4) | 1 of 2 |" in table


def test_the_laps_before_the_actor_learns_are_ranked_against_the_paired_change_per_run():
    """Four runs whose held laps (laps 0–1: delay 2000 steps of 1000) rank as their paired changes do give ρ = 1;
    the held laps are the laps before the actor learns, not the later ones; track_per_seed names each seed's track;
    a diverged run has no row."""
    from rtrrl.config import Params

    params = Params()
    params = dataclasses.replace(params, finetune=dataclasses.replace(params.finetune, delay_steps=2000),
                                 env=dataclasses.replace(params.env, track_per_seed=True))
    lap = lambda ret, off=0.0: {"return": ret, "off_road_fraction": off}
    runs = [{"cell": "lru", "seed": s, "before": [{"return": 0.0}], "after": [{"return": 10.0 * s}],
             "laps": [lap(100.0 * s, 0.5), lap(100.0 * s + 50), lap(-1000.0 * s)]} for s in range(4)]
    runs.append({"cell": "lru", "seed": 4, "before": [{"return": 0.0}], "diverged": "lap 0 diverged (…)"})
    summary, lines = finetune_study.behaviour_lines(runs, params)
    assert summary["spearman_rho"] == pytest.approx(1.0) and len(summary["runs"]) == 4
    assert summary["runs"][3] == {"cell": "lru", "seed": 3, "track": 23000, "held_lap_return": 325.0,
                                  "held_off_road": 0.25, "delta_paired": 30.0}
    assert lines[-1] == "| lru | 3 | 23000 | 325.0 | 0.25 | +30.0 |" and "laps 0–1" in lines[1]


def test_before_and_after_are_rescored_at_other_penalty_scales_without_the_diverged_runs():
    """r(k') = r_standard − (k'/k)·(r_standard − r(k)) for the study's episodes; here k = 0.02, so k' = 0.1 is 5×
    the penalty."""
    ep = lambda ret, std: {"return": ret, "return_standard": std}
    runs = [{"cell": "lru", "seed": 0, "before": [ep(480.0, 500.0)], "after": [ep(590.0, 600.0)]},
            {"cell": "lru", "seed": 1, "before": [ep(0.0, 0.0)], "diverged": "lap 0 diverged (…)"}]
    summary, lines = finetune_study.rescored_lines(runs, ["lru", "ctrnn"], 0.02)
    assert summary["lru"]["0.02"] == {"before": 480.0, "after": 590.0}
    assert summary["lru"]["0.1"] == pytest.approx({"before": 400.0, "after": 550.0})
    assert summary["lru"]["0.0"] == {"before": 500.0, "after": 600.0} and "ctrnn" not in summary
    assert (lines[3].startswith("| cell | k = 0.02 | k = 0.1 |")
            and lines[-1].startswith("| lru | 480.0 → 590.0 | 400.0 → 550.0 |"))


def test_the_reporting_table_shows_lap_10_and_the_best_lap_at_ours_and_the_authors_k_beside_the_drivers():
    """k' = 0.2 doubles the penalty (standard − return); the best lap is the lap whose mean over the tracks is highest,
    chosen at each k' (here lap 0 at k = 0.1, lap 1 at k = 0.2, where its smaller penalty wins); lap 10 is the last."""
    ep = lambda ret, std: {"return": ret, "return_standard": std}
    lap = lambda rets, stds: {"eval_returns": rets, "eval_return_standard": stds}
    runs = [{"cell": "lru", "seed": 0, "before": [ep(100.0, 300.0), ep(200.0, 300.0)],
             "after": [ep(300.0, 400.0), ep(250.0, 400.0)],
             "laps": [lap([500.0, 500.0], [900.0, 900.0]), lap([450.0, 450.0], [500.0, 500.0]),
                      lap([300.0, 250.0], [400.0, 400.0])]},
            {"cell": "lru", "seed": 1, "before": [ep(0.0, 0.0)], "diverged": "lap 0 diverged (…)"}]
    drivers = {"average-human": [ep(450.0, 700.0), ep(460.0, 720.0), ep(650.0, 900.0)],
               "expert": [ep(790.0, 890.0), ep(800.0, 900.0), ep(850.0, 930.0)]}
    summary, lines = finetune_study.reporting_lines(runs, ["lru", "ctrnn"], 0.1, "rtrrl", drivers)
    ours, authors = summary["lru"]["0.1"], summary["lru"]["0.2"]
    assert ours == {"median_before": 150.0, "median_lap_10": 275.0, "delta_paired_lap_10": 125.0,
                    "episodes_improved_lap_10": 2, "median_best_lap": 500.0, "delta_paired_best_lap": 350.0,
                    "episodes_improved_best_lap": 2}
    assert authors["median_before"] == pytest.approx(0.0) and authors["median_lap_10"] == pytest.approx(150.0)
    assert authors["median_best_lap"] == pytest.approx(400.0)  # lap 1: 500 − 2·50 beats lap 0's 900 − 2·400
    assert summary["average-human"] == {"0.1": 460.0, "0.2": pytest.approx(200.0)} and "ctrnn" not in summary
    assert lines[5].startswith("| lru | 0.1 | 150.0 [125.0, 175.0] | 275.0 [262.5, 287.5] | 500.0 [500.0, 500.0] |")
    assert lines[-4].startswith("| the demonstrator | 0.1 | | 460.0 (450 / 460 / 650) |")
    without = [{**runs[0], "laps": [{"eval_returns": [1.0, 2.0]}]}]  # laps not evaluated with standard returns
    assert "—" in finetune_study.reporting_lines(without, ["lru"], 0.1, "rtrrl", drivers)[1][5]


def test_a_study_made_before_a_setting_existed_resumes_at_that_settings_default(tmp_path):
    """Stored settings without finetune.anchor (the study predates it) resume with the default anchor 0 and
    refuse any other value, naming the params."""
    from experiments.studies.study_folder import check_resumable
    from rtrrl.config import Params, params_to_dict

    defaults = {"params": params_to_dict(Params())}
    old = {"algo": "rtrrl", "params": params_to_dict(Params())}
    del old["params"]["finetune"]["anchor"]
    (tmp_path / "settings.json").write_text(json.dumps(old))
    check_resumable(tmp_path, {"algo": "rtrrl", "params": params_to_dict(Params())}, defaults)
    anchored = params_to_dict(Params())
    anchored["finetune"]["anchor"] = 1.0
    with pytest.raises(SystemExit, match="params: "):
        check_resumable(tmp_path, {"algo": "rtrrl", "params": anchored}, defaults)


def test_two_studies_are_compared_episode_by_episode_on_the_same_clones():
    """B ends higher than A on one of the three episodes, the changes (A: +10, −50, +100; B: +20, −80, −50) agree
    in sign on two, the gaps are 10, 30 and 150; a study whose clone evaluated differently is refused."""
    from experiments.studies import compare_studies

    ep = lambda ret: {"return": ret}
    a = [{"cell": "lru", "seed": 0, "before": [ep(0.0), ep(100.0), ep(200.0)],
          "after": [ep(10.0), ep(50.0), ep(300.0)]},
         {"cell": "lru", "seed": 1, "before": [ep(0.0)], "diverged": "lap 0 diverged (…)"}]
    b = [{"cell": "lru", "seed": 0, "before": [ep(0.0), ep(100.0), ep(200.0)],
          "after": [ep(20.0), ep(20.0), ep(150.0)]},
         {"cell": "lru", "seed": 1, "before": [ep(0.0)], "after": [ep(5.0)]}]
    summary, lines = compare_studies.compare(a, b)
    assert summary["lru"] == {"episodes": 3, "a_paired": 10.0, "a_rose": 2, "b_paired": -50.0, "b_rose": 1,
                              "median_abs_gap": 30.0, "b_higher": 1, "same_sign": 2}
    assert lines[-1] == "| lru | 3 | +10.0 (2 of 3) | -50.0 (1 of 3) | 30.0 | 1 of 3 | 2 of 3 |"
    other = [{**b[0], "before": [ep(1.0), ep(100.0), ep(200.0)]}]
    with pytest.raises(SystemExit, match="not the same clones"):
        compare_studies.compare(a, other)


def test_the_comparison_says_what_changed_in_the_driving_over_the_runs_both_finished():
    """Median over episodes of after − before per driving measure; seed 1, which A did not finish, is left out."""
    from experiments.studies import compare_studies

    def ep(speed, standard=0.0, centre=2.0, off=0.0):
        return {"return": 0.0, "mean_speed": speed, "return_standard": standard, "mean_centre_distance": centre,
                "off_road_fraction": off}

    a = [{"cell": "lru", "seed": 0, "before": [ep(40.0), ep(40.0)], "after": [ep(42.0, 10.0), ep(46.0, 30.0, 1.0)]},
         {"cell": "lru", "seed": 1, "before": [ep(40.0)], "diverged": "lap 0 diverged (…)"}]
    b = [{"cell": "lru", "seed": 0, "before": [ep(40.0), ep(40.0)], "after": [ep(38.0), ep(40.0, off=0.5)]},
         {"cell": "lru", "seed": 1, "before": [ep(40.0)], "after": [ep(90.0, 500.0)]}]
    assert compare_studies.driving_changes(a[:1]) == {"mean_speed": 4.0, "return_standard": 20.0,
                                                      "mean_centre_distance": -0.5, "off_road_fraction": 0.0}
    assert compare_studies.driving_lines(a, b)[-1] == "| lru | +4, -1 | +20, +0 | -0.5, +0 | +0, +0.25 |"


def test_the_profile_goes_over_params_and_set_over_both(tmp_path):
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "lru_0.eqx").touch()  # parse_args only checks that the clone exists
    base = tmp_path / "base.yaml"
    data = yaml.safe_load((ROOT / "params.yaml").read_text())  # a params file writes every key
    data["env"]["lap_steps"], data["finetune"]["sigma_max"] = 777, 0.5
    base.write_text(yaml.safe_dump(data))
    argv = ["--cells", "lru", "--seeds", "0", "--checkpoints", str(tmp_path / "ckpt"), "--out", str(tmp_path / "out"),
            "--params", str(base), "--profile", "capped_shaped", "--set", "finetune.actor_lr=4e-6"]
    params = finetune_study.parse_args(argv).params
    profile = finetune_study.parse_args(argv[:8] + ["--profile", "capped_shaped"]).params
    assert params.env.lap_steps == 777  # from --params, which the profile leaves alone
    assert params.finetune.sigma_max == profile.finetune.sigma_max != 0.5  # the profile wins over --params
    assert params.finetune.actor_lr == 4e-6  # --set wins over both


def test_the_arms_table_pairs_each_recipe_with_the_baseline_draw_by_draw_and_checks_the_target(tmp_path):
    """Two draws: the arm ends 100 or 200 higher than the baseline on every episode, and above the demonstrator's
    450 in both draws (target met); the baseline's draw-2 median 300 is below it (not met)."""
    from experiments.studies import arms_table

    def study(folder, afters, before=0.0):
        ep = lambda ret: {"return": ret, "return_standard": ret + 100.0, "mean_speed": 40.0,
                          "mean_centre_distance": 2.0}
        lap = {"eval_returns": [0.0], "eval_return_standard": [100.0]}
        folder.mkdir(parents=True)
        (folder / "settings.json").write_text(json.dumps({"params": {"env": {"penalty_k": 0.1}}}))
        (folder / "scripted_drivers.json").write_text(json.dumps({"average-human": [ep(450.0)]}))
        for seed, after in enumerate(afters):
            finetune_study.save_run(folder, {"cell": "lru", "seed": seed, "before": [ep(before)],
                                             "after": [ep(after)], "laps": [lap, lap]})
        return folder

    base = [study(tmp_path / "b1", [500.0, 600.0]), study(tmp_path / "b2", [300.0, 300.0])]
    arm = [study(tmp_path / "a1", [600.0, 700.0]), study(tmp_path / "a2", [400.0, 500.0])]
    summary, lines = arms_table.table({"baseline": base, "arm": arm})
    row = summary["lru"]["arm"]
    assert row["lap_10"] == {"0.1": [650.0, 450.0], "0.2": [550.0, 350.0]}
    assert row["paired"] == {"median": 100.0, "higher": 4, "episodes": 4} and row["target"]
    assert not summary["lru"]["baseline"]["target"] and summary["lru"]["baseline"]["paired"] is None
    assert lines[-1].startswith("| lru | arm | 650.0 / 450.0 | 0.0 / 0.0 | 550.0 / 350.0 |") and "| met |" in lines[-1]


def test_ppo_is_not_evaluated_after_every_lap(tmp_path, capsys):
    """PPO is evaluated after its laps only, as in the paper's PPO table: the study refuses to do otherwise."""
    with pytest.raises(SystemExit) as exit_:
        finetune_study.parse_args(["--algo", "ppo", "--eval-every-lap", "--out", str(tmp_path / "study")])
    assert exit_.value.code == 2 and "--eval-every-lap: PPO is evaluated after its laps only" in capsys.readouterr().err
