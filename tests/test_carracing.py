"""CarRacing wrappers on the real environment, demo files, checkpoints, and the pipeline end to end."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import jax
import numpy as np
import pytest

from experiments import demos as demos_cmd
from experiments import evaluate as evaluate_cmd
from experiments import finetune as finetune_cmd
from experiments import pretrain as pretrain_cmd
from rtrrl.agent import AgentConfig
from rtrrl.checkpoint import CheckpointError, load_model, save_model
from rtrrl.config import Params
from rtrrl.data.carracing_demos import DemoFormatError, load_episode
from rtrrl.envs.carracing import FINETUNE_SEED, CentrelinePenalty, SteeringShift, make_carracing, trajectory_point
from rtrrl.optim import Optimizer, Schedule
from rtrrl.tasks import TASKS
from rtrrl.train.lap_run import find_wrapper, rtrrl_finetune
from rtrrl.train.ppo import PPOConfig, ppo_finetune

ROOT = Path(__file__).resolve().parents[1]


class ActionLog(gym.Wrapper):
    """Records the actions that reach the wrapped environment."""

    def __init__(self, env):
        super().__init__(env)
        self.actions = []

    def step(self, action):
        self.actions.append(np.array(action, np.float64))
        return self.env.step(action)


def test_centreline_penalty_is_k_times_the_distance_to_the_nearest_keypoint():
    env = CentrelinePenalty(gym.make("CarRacing-v3"), k=0.3)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(np.array([rng.uniform(-1, 1), 0.6, 0.0]))
        x, y = env.unwrapped.car.hull.position
        nearest = min(((x - tx) ** 2 + (y - ty) ** 2) ** 0.5 for _, _, tx, ty in env.unwrapped.track)
        assert info["centre_distance"] == pytest.approx(nearest, rel=1e-9)
        assert reward == pytest.approx(info["reward_standard"] - 0.3 * nearest, rel=1e-9, abs=1e-12)
        assert info["reward_modified"] == reward


def test_the_authors_double_count_differs_from_ours_by_the_previous_steps_penalty_in_gymnasiums_own_env():
    """One action sequence replayed through gymnasium's CarRacing-v3 with our penalty and with the authors'
    (c·p_t subtracted from the env's own cumulative reward after the step): r_ours − r_authors = c·p_{t−1}, the
    standard reward is the same, and the wheels' and log modes charge what they say."""
    c, steps = 0.1, 120
    ours = CentrelinePenalty(gym.make("CarRacing-v3"), k=c)
    authors = CentrelinePenalty(gym.make("CarRacing-v3"), k=c, double_count=True)
    wheels = CentrelinePenalty(gym.make("CarRacing-v3"), k=0.01, mode="wheels")
    logged = CentrelinePenalty(gym.make("CarRacing-v3"), k=c, mode="log")
    envs = (ours, authors, wheels, logged)
    for env in envs:
        env.reset(seed=5)
    rng = np.random.default_rng(1)
    previous = 0.0
    for t in range(steps):
        action = np.array([rng.uniform(-1, 1), rng.uniform(0.2, 0.8), 0.0])
        steps_now = [e.step(action) for e in envs]
        (_, r_ours, term, *_, info), (_, r_authors, *_, info_a), (*_, info_w), (*_, info_l) = steps_now
        assert not term
        assert r_ours - r_authors == pytest.approx(c * previous, abs=1e-9), t
        assert info_a["reward_standard"] == pytest.approx(info["reward_standard"], abs=1e-9)
        assert info_a["centre_distance"] == info["centre_distance"] == info["penalty"]
        car = wheels.unwrapped.car
        wheel_distances = [min(np.hypot(w.position[0] - x, w.position[1] - y) for _, _, x, y in wheels.unwrapped.track)
                           for w in car.wheels]
        assert info_w["penalty"] == pytest.approx(np.mean(wheel_distances), rel=1e-9)
        assert info_l["penalty"] == pytest.approx(np.log(1.0 + info["centre_distance"]), rel=1e-12)
        previous = info["centre_distance"]
    assert previous > 1.0  # the car left the centreline: the penalties were not all ≈ 0
    for env in envs:
        env.close()


def test_only_the_learners_environment_takes_the_authors_reward():
    p = Params()
    authors = dataclasses.replace(p, env=dataclasses.replace(p.env, penalty_mode="wheels", penalty_double_count=True))
    task = TASKS["carracing"]
    learner, evaluation = task.make_env(authors, learner=True), task.make_env(authors)
    for env, expected in ((learner, ("wheels", True)), (evaluation, ("hull", False))):
        penalty = find_wrapper(env, CentrelinePenalty)
        assert (penalty.mode, penalty.double_count) == expected
        env.close()


def test_steering_shift_applies_exactly_after_n_steps_across_episodes():
    inner = ActionLog(gym.make("CarRacing-v3", max_episode_steps=4))
    env = SteeringShift(inner, delta=0.2, after_steps=6)
    env.reset(seed=0)
    steer = [0.0, 0.5, 0.9, -0.3, 0.1, 0.95, 0.0, 0.9, -1.0]
    for t, s in enumerate(steer):
        _, _, terminated, truncated, info = env.step(np.array([s, 0.1, 0.0]))
        assert info["steering_shifted"] == (t >= 6)
        if terminated or truncated:
            env.reset(seed=0)
    got = [a[0] for a in inner.actions]
    expected = steer[:6] + [np.clip(s + 0.2, -1, 1) for s in steer[6:]]
    np.testing.assert_allclose(got, expected)


def test_the_policy_box_is_clipped_to_the_environment_box_and_the_applied_action_is_reported():
    """Gas < 0 and brake < 0 from the policy's symmetric box act like 0 in CarRacing; info says what was applied."""
    env, raw = make_carracing(scale=False), gym.make("CarRacing-v3")
    env.reset(seed=2), raw.reset(seed=2)
    for proposed, applied in [([0.3, -0.7, -0.2], [0.3, 0.0, 0.0]), ([-1.0, 0.8, -1.0], [-1.0, 0.8, 0.0]),
                              ([0.1, -0.1, 0.6], [0.1, 0.0, 0.6])]:
        obs, _, _, _, info = env.step(np.array(proposed))
        obs_raw, reward_raw, *_ = raw.step(np.array(applied))
        np.testing.assert_array_equal(info["action"], applied)
        assert np.array_equal(obs, obs_raw) and info["reward_standard"] == reward_raw


def test_observations_are_scaled_to_the_unit_interval():
    env = make_carracing()
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(np.zeros(3))
    assert obs.dtype == np.float32 and obs.shape == (96, 96, 3) and 0.0 <= obs.min() and obs.max() <= 1.0


def test_demo_files_with_the_wrong_shape_or_dtype_are_rejected(tmp_path):
    good = dict(obs=np.zeros((5, 96, 96, 3), np.uint8), action=np.zeros((5, 3), np.float32),
                reward=np.zeros(5, np.float32), track_seed=np.int64(0), driver=np.str_("{}"))
    np.savez(tmp_path / "ok.npz", **good)
    assert len(load_episode(tmp_path / "ok.npz")) == 5
    for field, bad, message in [
        ("obs", np.zeros((5, 64, 64, 3), np.uint8), "field 'obs' has shape"),
        ("action", np.zeros((5, 3), np.float64), "field 'action' has dtype float64"),
        ("reward", np.zeros(4, np.float32), "differ in length"),
        ("action", np.full((5, 3), np.nan, np.float32),
         r"field 'action' has 15 non-finite value\(s\), the first \(nan\)"),
    ]:
        path = tmp_path / f"bad_{field}.npz"
        np.savez(path, **{**good, field: bad})
        with pytest.raises(DemoFormatError, match=message) as err:
            load_episode(path)
        assert str(path) in str(err.value)


@pytest.mark.slow
def test_pipeline_demos_pretrain_evaluate_finetune_resume(tmp_path):
    demos = tmp_path / "demos"
    demos_cmd.main(["--out", str(demos), "--episodes", "2", "--frames", "80"])
    ckpt = tmp_path / "lru_0.eqx"
    pretrain_cmd.main(["--all-cores", "--demos", str(demos), "--cell", "lru", "--hidden", "8", "--out", str(ckpt),
                       "--epochs", "2", "--seq-len", "16", "--history", str(tmp_path / "history.json")])
    history = json.loads((tmp_path / "history.json").read_text())
    assert len(history) == 2 and all(np.isfinite(row["val_loss"]) for row in history)
    spec, model, meta = load_model(ckpt, expect={"cell": "lru", "hidden": 8})
    assert meta["stage"] == "pretrain"
    with pytest.raises(CheckpointError, match="written for cell='lru', but cell='lrcssm'"):
        load_model(ckpt, expect={"cell": "lrcssm"})

    evaluate_cmd.main(["--all-cores", "--checkpoint", str(ckpt), "--out", str(tmp_path / "eval.json"),
                       "--tracks", "10001", "--lap-steps", "30", "--trajectories", str(tmp_path / "traj.npz")])
    ev = json.loads((tmp_path / "eval.json").read_text())
    assert ev["episodes"][0]["steps"] == 30 and np.isfinite(ev["median_return"])
    assert np.load(tmp_path / "traj.npz")["episode_0"].shape == (30, 7)
    actions = lambda file: np.load(file)["episode_0"][:, 4:]  # steer, gas, brake applied
    for name, extra in (("mode2", []), ("sampled", ["--sample-seed", "1"]),
                        ("capped", ["--sample-seed", "1", "--sigma-max", "0.06"])):
        evaluate_cmd.main(["--all-cores", "--checkpoint", str(ckpt), "--out", str(tmp_path / f"{name}.json"),
                           "--tracks", "10001", "--lap-steps", "30", "--trajectories", str(tmp_path / f"{name}.npz"),
                           *extra])
    assert json.loads((tmp_path / "sampled.json").read_text())["actions"] == "sampled (seed 1, σ ≤ 2.0)"
    np.testing.assert_array_equal(actions(tmp_path / "mode2.npz"), actions(tmp_path / "traj.npz"))  # the mode
    assert not np.array_equal(actions(tmp_path / "sampled.npz"), actions(tmp_path / "traj.npz"))
    # the same noise under fine-tuning's σ cap: the first steer lies closer to the mode's
    first_steer_off = lambda name: abs(actions(tmp_path / f"{name}.npz")[0, 0] - actions(tmp_path / "traj.npz")[0, 0])
    assert 0 < first_steer_off("capped") < first_steer_off("sampled")
    assert ev["episodes"][0]["mean_gas"] >= 0 and ev["episodes"][0]["mean_abs_steer"] >= 0

    # fine-tuning killed in the middle of lap 2, then resumed by rerunning the command
    run = tmp_path / "ft"
    config = AgentConfig(actor_optimizer=Optimizer(Schedule(1e-4)), critic_optimizer=Optimizer(Schedule(1e-3)))
    env = make_carracing(max_episode_steps=25)
    steps = [0]

    def dies_in_lap_two(env, info):
        steps[0] += 1
        if steps[0] == 60:
            raise KeyboardInterrupt
        return trajectory_point(env, info)

    with pytest.raises(KeyboardInterrupt):
        rtrrl_finetune(env, spec, model, config, run, laps=3, record=dies_in_lap_two,
                 summarise_trace=TASKS["carracing"].summarise_trace, progress=False)
    finished = [json.loads(line) for line in (run / "laps.jsonl").read_text().splitlines()]
    assert [lap["lap"] for lap in finished] == [0, 1]
    finetune_cmd.main(["--checkpoint", str(ckpt), "--out", str(run), "--laps", "3", "--lap-steps", "25",
                       "--actor-lr", "1e-4", "--critic-lr", "1e-3", "--summary", str(tmp_path / "ft.json"),
                       "--all-cores"])
    laps = [json.loads(line) for line in (run / "laps.jsonl").read_text().splitlines()]
    assert [lap["lap"] for lap in laps] == [0, 1, 2]
    assert laps[:2] == finished, "finished laps must survive the crash unchanged"
    assert all(lap["steps"] == 25 and np.isfinite(lap["return"]) and np.isfinite(lap["mean_td_error"]) for lap in laps)
    diagnostics = ["mean_sigma_0", "mean_sigma_2", "mean_param_distance", "first_value", "discounted_return",
                   "mean_speed", "off_road_fraction", "mean_abs_td_error", "mean_skipped"]
    assert all(np.isfinite(laps[-1][k]) for k in diagnostics) and laps[-1]["mean_param_distance"] > 0
    assert sorted(np.load(run / "laps.npz").files) == ["lap_000", "lap_001", "lap_002"]
    tuned_spec, tuned, tuned_meta = load_model(run / "actor.eqx", expect={"cell": "lru"})
    assert tuned_meta["laps"] == 3

    # evaluated after every lap (the paper's line plot): the last lap's numbers are the saved actor's evaluation
    every = tmp_path / "ft_eval"
    finetune_cmd.main(["--checkpoint", str(ckpt), "--out", str(every), "--laps", "2", "--lap-steps", "25",
                       "--actor-lr", "1e-4", "--critic-lr", "1e-3", "--eval-every-lap",
                       "--set", "env.eval_tracks=[10001, 10002]", "--all-cores"])
    laps = [json.loads(line) for line in (every / "laps.jsonl").read_text().splitlines()]
    evaluate_cmd.main(["--all-cores", "--checkpoint", str(every / "actor.eqx"), "--out", str(tmp_path / "every.json"),
                       "--tracks", "10001", "10002", "--lap-steps", "25"])
    after = json.loads((tmp_path / "every.json").read_text())
    assert [len(lap["eval_returns"]) for lap in laps] == [2, 2] and laps[0]["eval_returns"] != laps[1]["eval_returns"]
    assert laps[-1]["eval_returns"] == pytest.approx([e["return"] for e in after["episodes"]], rel=1e-6)
    assert laps[-1]["eval_median_return"] == pytest.approx(after["median_return"], rel=1e-6)

    # the PPO baseline, killed in lap 2 and resumed, ends exactly where an uninterrupted run ends
    ppo_argv = ["--algo", "ppo", "--checkpoint", str(ckpt), "--laps", "3", "--lap-steps", "25", "--actor-lr", "1e-3",
                "--critic-lr", "1e-3", "--chunk", "8", "--no-eval-every-lap", "--all-cores"]
    finetune_cmd.main(ppo_argv + ["--out", str(tmp_path / "ppo_straight")])
    steps[0] = 0
    with pytest.raises(KeyboardInterrupt):
        ppo_finetune(make_carracing(max_episode_steps=25), spec, model,
                     PPOConfig(actor_lr=1e-3, critic_lr=1e-3, chunk=8), tmp_path / "ppo", laps=3,
                     lap_track=lambda lap: FINETUNE_SEED, summed_info=TASKS["carracing"].summed_info,
                     record=dies_in_lap_two, summarise_trace=TASKS["carracing"].summarise_trace, progress=False)
    finetune_cmd.main(ppo_argv + ["--out", str(tmp_path / "ppo")])
    untimed = lambda folder: [{k: v for k, v in json.loads(line).items() if not k.endswith("_seconds")}
                              for line in (folder / "laps.jsonl").read_text().splitlines()]
    straight, resumed = untimed(tmp_path / "ppo_straight"), untimed(tmp_path / "ppo")
    untimed = lambda laps: [{k: v for k, v in lap.items() if k != "time"} for lap in laps]  # when each lap ended
    assert [lap["lap"] for lap in resumed] == [0, 1, 2] and untimed(resumed) == untimed(straight)
    assert all(np.isfinite(lap["mean_value_loss"]) and lap["skipped_updates"] == 0 for lap in resumed)
    leaves = lambda folder: jax.tree.leaves(load_model(folder / "actor.eqx")[1].actor)
    assert all(np.array_equal(a, b) for a, b in zip(leaves(tmp_path / "ppo_straight"), leaves(tmp_path / "ppo")))
    assert not all(np.array_equal(a, b) for a, b in zip(leaves(tmp_path / "ppo"), jax.tree.leaves(model.actor)))


def test_checkpoints_refuse_non_finite_weights(tmp_path):
    from rtrrl.model import ModelSpec

    spec = ModelSpec("lru", 4, (1.0,), (3,))
    model = spec.build(jax.random.PRNGKey(0))
    save_model(tmp_path / "m.eqx", spec, model)
    bad = jax.tree.map(lambda a: a * np.nan, model)
    with pytest.raises(FloatingPointError, match="non-finite"):
        save_model(tmp_path / "bad.eqx", spec, bad)
    assert not (tmp_path / "bad.eqx").exists()
    (tmp_path / "corrupt.eqx").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="corrupt.eqx"):
        load_model(tmp_path / "corrupt.eqx")


def test_a_checkpoint_made_for_the_old_asymmetric_box_is_refused_naming_both_boxes(tmp_path):
    import struct

    spec = {"cell": "lru", "hidden": 4, "action_low": [-1.0, 0.0, 0.0], "action_high": [1.0, 1.0, 1.0],
            "obs_shape": [3]}
    header = json.dumps({"format": "rtrrl-model-v1", "spec": spec, "meta": {}}).encode()
    (tmp_path / "old.eqx").write_bytes(struct.pack("<Q", len(header)) + header)
    with pytest.raises(CheckpointError) as err:
        load_model(tmp_path / "old.eqx")
    message = str(err.value)
    assert "old.eqx" in message and "low=[-1.0, 0.0, 0.0], high=[1.0, 1.0, 1.0]" in message
    assert "m·tanh(u)" in message and "[1.0, 1.0, 1.0]" in message


def test_a_lap_is_committed_by_the_state_file_whatever_laps_jsonl_shows(tmp_path):
    from rtrrl.flat import Buffers
    from rtrrl.train.lap_run import LapCheckpoints

    store = LapCheckpoints(tmp_path)
    buffers = Buffers(np.ones(4, np.float32), np.zeros(2, np.uint32))
    store.save([{"lap": 0, "return": 1.0}], {"lap_000": np.zeros((3, 4))}, buffers, env_steps=40)
    store.laps_file.write_text("")  # killed after the state was written, before laps.jsonl
    summaries, traces, loaded, steps = store.load()
    assert summaries == [{"lap": 0, "return": 1.0}] and list(traces) == ["lap_000"] and steps == 40
    np.testing.assert_array_equal(loaded.real, buffers.real)
    store.laps_file.write_text('{"lap": 0, "return": 1.0}\n{"lap": 1, "return": 2.0}\n')  # a lap not committed
    assert store.load()[0] == [{"lap": 0, "return": 1.0}]


def test_a_diverged_lap_stops_the_run_and_is_not_recorded(tmp_path):
    from rtrrl.flat import Buffers
    from rtrrl.train.lap_run import LapRun, RunDiverged

    buffers = Buffers(np.ones(4, np.float32), np.zeros(2, np.uint32))
    run = LapRun(tmp_path, laps=3, progress=False)
    run.lap_done({"return": 1.0, "steps": 10, "mean_value": 0.5, "mean_restored": 0.0}, [], buffers)
    with pytest.raises(RunDiverged, match="lap 1 diverged .*mean_value"):
        run.lap_done({"return": -992.0, "steps": 10, "mean_value": float("nan"), "mean_restored": 0.0}, [], buffers)
    with pytest.raises(RunDiverged, match="restored"):
        run.lap_done({"return": 5.0, "steps": 10, "mean_value": 0.5, "mean_restored": 0.01}, [], buffers)
    assert [json.loads(line)["lap"] for line in (tmp_path / "laps.jsonl").read_text().splitlines()] == [0]
    assert LapRun(tmp_path, laps=3, progress=False).remaining == 2  # a resumed run starts after the good lap


def test_the_scripted_drivers_stay_on_the_road_the_expert_drives_better_and_the_command_prints_the_returns(capsys):
    """The demonstrator drives (a broken controller leaves the road or stands still) and says how well; the
    expert, the measure of what the modified reward leaves to gain, is faster and closer to the centreline."""
    from experiments.studies.scripted_drivers import main
    from rtrrl.envs.drivers import AverageHumanDriver, ExpertDriver, drive

    env = make_carracing(0.1)
    row, expert = (drive(env, driver, track=1, frames=300) for driver in (AverageHumanDriver(seed=0), ExpertDriver()))
    assert row["frames"] == 300 and not row["lap_finished"]
    assert row["speed"] > 30.0 and row["return_standard"] > 200.0  # ≈ 90 tiles in 6 s
    assert expert["frames"] == 300 and expert["speed"] > row["speed"] + 5
    penalty = lambda r: r["return_standard"] - r["return"]  # k · Σ distance from the centreline
    assert expert["return"] > row["return"] + 50 and penalty(expert) < penalty(row)
    main(["--tracks", "1"])
    assert "| 1 |" in capsys.readouterr().out
    main(["--tracks", "1", "--driver", "expert"])
    assert "| 1 |" in capsys.readouterr().out


def test_tile_shaping_is_potential_based_and_takes_the_tile_spikes_out_of_the_learners_reward():
    """Σ γ^t F_t telescopes to γ^T Φ(s_T) − Φ(s_0) (so the optimal policies stay), the returned reward is the
    environment's, and for the scripted driver the learner's reward r + F varies ≥ 3× less per step than r."""
    from rtrrl.envs.carracing import PotentialShaping
    from rtrrl.envs.drivers import AverageHumanDriver

    gamma = 0.99
    env, plain = PotentialShaping(make_carracing(0.1), gamma), make_carracing(0.1)
    driver, twin = AverageHumanDriver(seed=0), AverageHumanDriver(seed=0)
    _, info = env.reset(seed=20000)
    plain.reset(seed=20000)
    driver.reset(env), twin.reset(plain)
    phi0, rewards, shaping = env.potential, [], []
    for _ in range(400):
        _, reward, terminated, truncated, info = env.step(driver(env))
        _, reward_plain, *_ = plain.step(twin(plain))
        assert reward == reward_plain
        rewards.append(reward), shaping.append(info["reward_shaping"])
    discounts = gamma ** np.arange(len(shaping))
    assert np.sum(discounts * shaping) == pytest.approx(gamma ** len(shaping) * env.potential - phi0, abs=1e-6)
    rewards, learner = np.asarray(rewards), np.asarray(rewards) + np.asarray(shaping)
    assert learner.std() * 3 < rewards.std()


def test_with_tile_shaping_the_learner_gets_the_shaped_reward_and_the_lap_log_the_environments():
    """run_episodes hands r + F to the driver and sums r into the episode's return (params env.tile_shaping)."""
    from rtrrl.config import Params
    from rtrrl.train.online import run_episodes

    class Recorder:
        metric_names, gamma = (), 0.99

        def __init__(self):
            self.rewards = []

        def begin(self, obs):
            return np.array([0.0, 0.3, 0.0])

        def step(self, obs, reward, terminated, truncated, obs_start):
            self.rewards.append(reward)
            return np.array([0.0, 0.3, 0.0]), None

        def end(self):
            return {}

    p = Params()
    shaped = dataclasses.replace(p, env=dataclasses.replace(p.env, tile_shaping=True, lap_steps=120))
    env = TASKS["carracing"].make_env(shaped)
    recorder = Recorder()
    (lap,) = run_episodes(env, recorder, lambda i: 20000, episodes=1, summed_info=("reward_shaping",))
    env.close()
    assert len(recorder.rewards) == 120
    assert sum(recorder.rewards) == pytest.approx(lap["return"] + lap["reward_shaping"], rel=1e-6)
    assert abs(lap["reward_shaping"]) > 1.0  # the shaping did act


def test_every_fine_tuning_lap_drives_the_seeds_track_also_after_a_resume(tmp_path):
    """Every lap starts where track finetune_track starts (read off each lap's first trajectory point, the car's
    position), also the laps of a resumed run; with env.track_per_seed, seed s drives track finetune_track + 1000·s."""
    from rtrrl.model import ModelSpec
    from rtrrl.policy import action_scale

    task = TASKS["carracing"]
    spec = ModelSpec("lru", 4, action_scale(task.action_low, task.action_high), (96, 96, 3))
    save_model(tmp_path / "m.eqx", spec, spec.build(jax.random.PRNGKey(0)))
    common = ["--checkpoint", str(tmp_path / "m.eqx"), "--lap-steps", "3", "--track-seed", "20010",
              "--no-eval-every-lap", "--all-cores"]
    finetune_cmd.main(common + ["--out", str(tmp_path / "same"), "--laps", "1"])
    finetune_cmd.main(common + ["--out", str(tmp_path / "same"), "--laps", "2"])  # resumes
    finetune_cmd.main(common + ["--out", str(tmp_path / "per_seed"), "--laps", "2", "--seed", "2", "--track-per-seed"])

    def start(track: int) -> np.ndarray:
        env = make_carracing(max_episode_steps=3)
        env.reset(seed=track)
        _, _, _, _, info = env.step(np.zeros(3))
        point = np.asarray(trajectory_point(env, info)[:2])
        env.close()
        return point

    first_points = lambda run: [np.load(tmp_path / run / "laps.npz")[f"lap_{k:03d}"][0, :2] for k in range(2)]
    for run, track in (("same", 20010), ("per_seed", 22010)):
        for point in first_points(run):
            np.testing.assert_allclose(point, start(track), atol=0.5)  # one step of a different action
    assert np.linalg.norm(start(22010) - start(20010)) > 1.0  # different tracks


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 if hasattr(os, "sched_getaffinity") else True,
                    reason="needs two cores to compare against one")
def test_behaviour_cloning_gives_the_same_model_on_one_core_and_on_two(tmp_path):
    """The commands pin themselves to one core (unless --all-cores): XLA splits a kernel's work over the cores
    the process may use, and the rounding follows the split, so unpinned weights depend on the core count."""
    demos_cmd.main(["--out", str(tmp_path / "demos"), "--episodes", "1", "--frames", "60"])
    weights = {}
    for name, prefix in (("one", ["taskset", "-c", "0"]), ("two", [])):
        subprocess.run([*prefix, sys.executable, str(ROOT / "experiments" / "pretrain.py"), "--demos",
                        str(tmp_path / "demos"), "--cell", "lrcssm", "--hidden", "8", "--epochs", "1",
                        "--seq-len", "16", "--no-keep-best", "--out", str(tmp_path / f"{name}.eqx")],
                       check=True, capture_output=True)
        model = load_model(tmp_path / f"{name}.eqx")[1]
        weights[name] = [np.asarray(leaf) for leaf in jax.tree.leaves(model) if hasattr(leaf, "shape")]
    assert all(np.array_equal(a, b) for a, b in zip(weights["one"], weights["two"], strict=True))
