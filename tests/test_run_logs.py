"""MCAP run logs: real files written by a simulated run, read back, segmented, truncated and corrupted.
Bags from other writers (a real car's types, rosbag2 folders): tests/test_foreign_bags.py."""

import json
import warnings

import pytest
from mcap.reader import make_reader

from rtrrl.envs.line_drivers import make_driver
from rtrrl.envs.line_tracking import LineTrackingConfig, make_linetracking
from rtrrl.logs.laps import main, segment_laps
from rtrrl.logs.reader import DamagedLogWarning, read_run_log
from rtrrl.logs.writer import McapRecorder, RunLogWriter


@pytest.fixture(scope="module")
def simulated_run(tmp_path_factory):
    """3 laps + part of a 4th by a late-reacting driver with a steering offset (so it needs interventions)."""
    path = tmp_path_factory.mktemp("logs") / "run.mcap"
    env = make_linetracking(LineTrackingConfig(d_max=0.15), shift_rad=0.1, shift_after_steps=300)
    env = McapRecorder(env, path, {"cell": "lrcssm", "seed": 3, "params": {"laps": 3}}, event_frame_every=5,
                       chunk_size=64 * 1024)
    driver = make_driver("late", 0)
    env.reset(seed=0)
    driver.reset(env)
    laps, ret = [], 0.0
    for _ in range(7000):
        _, reward, _, truncated, info = env.step(driver(env))
        ret += reward
        if truncated:
            laps.append({"return": ret, "interventions": info["interventions"], "finished": info["lap_finished"]})
            ret = 0.0
            env.reset()
    env.close()
    return path, laps


def test_laps_from_the_log_match_the_simulators_own_laps(simulated_run):
    path, sim_laps = simulated_run
    assert len(sim_laps) >= 3 and all(lap["finished"] for lap in sim_laps)
    assert sum(lap["interventions"] for lap in sim_laps) > 0
    log = read_run_log(path)
    assert log.damage is None
    laps = segment_laps(log)
    complete = [lap for lap in laps if lap.complete]
    assert len(complete) == len(sim_laps)
    for got, want in zip(complete, sim_laps, strict=True):
        assert got.reward == pytest.approx(want["return"], rel=1e-5)  # rewards are logged as float32
        assert got.interventions == want["interventions"]
        assert 0.0 < got.mean_distance < got.max_distance <= 0.15 + 0.02
    assert not laps[-1].complete  # the trailing part of the 4th lap
    assert log.event_frames == 7000 // 5
    assert log.metadata["rtrrl_run"]["cell"] == "lrcssm" and log.metadata["rtrrl_run"]["seed"] == "3"


def test_the_command_prints_the_simulated_laps_as_strict_json(simulated_run, capsys):
    path, sim_laps = simulated_run
    main([str(path), "--json"])
    rows = json.loads(capsys.readouterr().out, parse_constant=lambda name: pytest.fail(f"not strict JSON: {name}"))
    assert [row["complete"] for row in rows] == [True] * len(sim_laps) + [False]  # the run starts at the segment
    assert [row["reward"] for row in rows[:-1]] == pytest.approx([lap["return"] for lap in sim_laps], rel=1e-5)
    assert all(0.0 < row["mean_distance"] < row["max_distance"] for row in rows)


def test_log_uses_ros2_encoding_standard_types_small_zstd_chunks(simulated_run):
    path, _ = simulated_run
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
    assert header.profile == "ros2"
    schemas = {s.name for s in summary.schemas.values()}
    assert schemas == {"geometry_msgs/msg/PoseStamped", "ackermann_msgs/msg/AckermannDriveStamped",
                       "std_msgs/msg/Float32", "std_msgs/msg/Bool", "sensor_msgs/msg/Image"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {c.topic for c in summary.channels.values()} == {"/pose", "/drive", "/rtrrl/reward",
                                                            "/rtrrl/intervention", "/dvs/event_frame"}
    assert len(summary.chunk_indexes) > 3
    assert all(c.compression == "zstd" and c.uncompressed_size <= 256 * 1024 for c in summary.chunk_indexes)


def test_a_log_truncated_at_half_still_yields_the_laps_before_the_cut(simulated_run, tmp_path):
    path, _ = simulated_run
    full = [lap for lap in segment_laps(read_run_log(path)) if lap.complete]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.warns(DamagedLogWarning, match=r"cut\.mcap: damaged at byte \d+"):
        log = read_run_log(cut)
    laps = [lap for lap in segment_laps(log) if lap.complete]
    assert 1 <= len(laps) < len(full)
    for got, want in zip(laps, full, strict=False):
        assert got == want


def test_a_flipped_byte_inside_a_chunk_is_caught_by_the_crc_and_earlier_laps_survive(simulated_run, tmp_path):
    path, _ = simulated_run
    full = [lap for lap in segment_laps(read_run_log(path)) if lap.complete]
    data = bytearray(path.read_bytes())
    data[int(len(data) * 0.5)] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.warns(DamagedLogWarning, match="flipped.mcap"):
        log = read_run_log(bad)
    assert log.damage is not None
    laps = [lap for lap in segment_laps(log) if lap.complete]
    assert 1 <= len(laps) <= len(full) and laps == full[: len(laps)]


def test_garbage_and_empty_files_warn_instead_of_crashing(tmp_path):
    for name, content in [("empty.mcap", b""), ("garbage.mcap", b"\x89MCAP0\r\n" + b"\x07" * 100)]:
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.warns(DamagedLogWarning, match=name):
            log = read_run_log(path)
        assert len(log.poses) == 0


def test_a_run_closed_before_its_first_step_has_no_laps_and_no_error(tmp_path):
    with RunLogWriter(tmp_path / "empty.mcap", {"cell": "lrcssm"}, {"start_finish": [[0, -1], [0, 1]]}):
        pass
    log = read_run_log(tmp_path / "empty.mcap")
    assert log.damage is None and log.channels == {} and log.metadata["rtrrl_run"]["cell"] == "lrcssm"
    with pytest.warns(UserWarning, match="empty.mcap: no poses on /pose; no laps"):
        assert segment_laps(log) == []


def laps_command(path, *args) -> tuple[int, str, str]:
    """`python -m rtrrl.logs.laps PATH ARGS` in this process: (exit code, stdout, stderr); anything but a
    normal end or an `error:` exit fails the test (a traceback)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning printed in Python's format would be a second line
        try:
            main([str(path), *args])
            code = 0
        except SystemExit as exit:
            assert isinstance(exit.code, str) and exit.code.startswith("error: ") and "\n" not in exit.code, exit.code
            code, message = 1, exit.code
            err.write(message + "\n")
    return code, out.getvalue(), err.getvalue()


def test_a_log_cut_before_its_first_pose_is_one_error_naming_the_damage_not_the_metadata(simulated_run, tmp_path):
    path, _ = simulated_run
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:300])  # the header and part of the metadata
    for extra in ([], ["--start-finish", "0", "-1", "0", "1"]):
        code, out, err = laps_command(cut, *extra)
        assert code == 1 and out == "" and len(err.splitlines()) == 1, err
        assert "cut.mcap: damaged at byte" in err and "no laps readable" in err and "metadata" not in err


def test_a_log_cut_after_an_intact_lap_yields_that_lap_with_one_warning_line(simulated_run, tmp_path):
    path, _ = simulated_run
    (first, *_), data = [lap for lap in segment_laps(read_run_log(path)) if lap.complete], path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.45)])  # into lap 2 of 3
    code, out, err = laps_command(cut, "--json")
    rows = json.loads(out)
    assert code == 0 and rows[0]["complete"] and rows[0]["reward"] == pytest.approx(first.reward)
    assert err.splitlines() == [next(line for line in err.splitlines() if line.startswith("warning: "))]
    assert "cut.mcap: damaged at byte" in err


def test_random_cuts_and_byte_flips_of_a_real_log_never_give_a_traceback(simulated_run, tmp_path):
    """Whatever the damage: a table with one warning line, or one `error:` line and exit code 1."""
    import numpy as np

    path, _ = simulated_run
    data, rng = path.read_bytes(), np.random.default_rng(34)
    bad, outcomes = tmp_path / "fuzzed.mcap", []
    for i in range(36):
        if i % 2 == 0:  # a cut, more of them early in the file, where the header, metadata and first chunks are
            mutated = data[: int(len(data) * rng.random() ** 3)]
        else:
            mutated = bytearray(data)
            for offset in rng.integers(0, len(data), size=rng.integers(1, 4)):
                mutated[offset] ^= 1 << int(rng.integers(0, 8))
            mutated = bytes(mutated)
        bad.write_bytes(mutated)
        code, out, err = laps_command(bad)
        assert len(err.splitlines()) <= 1, err
        outcomes.append(code)
    assert 0 in outcomes and 1 in outcomes
