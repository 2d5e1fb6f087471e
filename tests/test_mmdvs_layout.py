"""The real MMDVS-LF layout (CPS-TUWien/mmdvs, training_scripts/dataloader.py): a flat folder of frame files read
in name order, `data` (H, W, 2) at 128 × 256 or 256 × 512 cast to float, model input `data * filtered_owp_mask`,
steering `action[0]`. Files here are written the way that code reads them; the loader pools them to 64 × 128."""

import json
import re

import numpy as np
import pytest

from experiments import pretrain as pretrain_cmd
from rtrrl.checkpoint import load_model
from rtrrl.data.carracing_demos import load_episode
from rtrrl.data.checked_npz import DemoFormatError
from rtrrl.data.mmdvs import BINARY, DEFAULT_ACTION, TIME_SURFACE, load_dataset, load_frame, load_session, write_frame
from rtrrl.envs.line_tracking import CRUISE_SPEED, LineTracking, LineTrackingConfig


def real_frame(path, data, mask=None, action=(0.1,)):
    """A frame file as the dataset's code reads it: channel-last data, a mask broadcasting against it."""
    mask = np.ones((*data.shape[:2], 1), bool) if mask is None else mask
    np.savez_compressed(path, data=data, filtered_owp_mask=mask, action=np.asarray(action, np.float64))
    return path


def time_surface(rng, shape=(128, 256, 2), fraction=0.1):
    """Float32 time surface: exp(−Δt/τ) ∈ (0, 1] where a pixel had an event, else 0."""
    return np.where(rng.random(shape) < fraction, rng.uniform(0.05, 1.0, shape), 0.0).astype(np.float32)


def test_a_float_time_surface_at_128x256_is_masked_then_max_pooled(tmp_path):
    data = np.zeros((128, 256, 2), np.float32)
    mask = np.ones((128, 256, 1), bool)
    data[0:2, 0:2, 0] = [[0.2, 0.9], [0.5, 0.0]]
    mask[0, 1, 0] = False  # the 0.9 is filtered out: the block's most recent surviving event is 0.5
    data[6:8, 14:16, 1] = [[0.1, 0.3], [0.0, 0.0]]  # block (3, 7) of the OFF channel
    frame, action, kind = load_frame(real_frame(tmp_path / "f.npz", data, mask, action=(-0.25,)))
    assert frame.shape == (64, 128, 2) and frame.dtype == np.float32 and kind == TIME_SURFACE
    assert frame[0, 0, 0] == pytest.approx(0.5) and frame[3, 7, 1] == pytest.approx(0.3)
    frame[0, 0, 0] = frame[3, 7, 1] = 0
    assert not frame.any()
    assert action.tolist() == [-0.25, 0.5, 0.0]


def test_an_all_zero_mask_gives_all_zero_frames_for_every_kind(tmp_path):
    rng = np.random.default_rng(0)
    events = (rng.random((128, 256, 2)) < 0.2).astype(np.uint8)
    for name, data in [("surface", time_surface(rng)), ("binary", events), ("counts", 3 * events)]:
        path = real_frame(tmp_path / f"{name}.npz", data, mask=np.zeros((128, 256, 1), bool))
        assert load_frame(path)[0].max() == 0 and data.max() > 0


def test_binary_frames_are_or_pooled_and_counts_sum_pooled_per_session(tmp_path):
    binary, counts = tmp_path / "binary", tmp_path / "counts"
    binary.mkdir(), counts.mkdir()
    frame = np.zeros((128, 256, 2), np.uint8)
    frame[10:12, 20:22, 0] = 1  # a full 2 × 2 block: 4 events
    frame[11, 41, 1] = 1  # one event in block (5, 20)
    for folder in (binary, counts):
        real_frame(folder / "0000.npz", frame)
    busy = np.zeros_like(frame)
    busy[0, 0, 0], busy[1, 1, 0] = 3, 2  # an integer frame with counts > 1 makes its session a count session
    real_frame(counts / "0001.npz", busy)

    obs, _ = load_session(binary)
    assert obs.dtype == np.uint8 and obs[0, 5, 10, 0] == 1 and obs[0, 5, 20, 1] == 1 and obs.sum() == 2
    obs, _ = load_session(counts)
    assert obs.dtype == np.float32 and obs[0, 5, 10, 0] == 4 and obs[0, 5, 20, 1] == 1 and obs[0].sum() == 5
    assert obs[1, 0, 0, 0] == 5 and obs[1].sum() == 5


def test_layouts_channel_first_or_last_row_or_x_major_and_every_resolution_give_the_same_frame(tmp_path):
    rng = np.random.default_rng(1)
    small = (rng.random((64, 128, 2)) < 0.1).astype(np.uint8)
    upscaled = {k: np.kron(small, np.ones((k, k, 1), np.uint8)) for k in (1, 2, 4)}  # each event fills its block
    variants = {
        "64x128_last": upscaled[1], "128x256_last": upscaled[2], "256x512_last": upscaled[4],
        "128x256_first": np.moveaxis(upscaled[2], -1, 0), "128x256_xmajor": upscaled[2].swapaxes(0, 1),
        "256x512_first_xmajor": np.moveaxis(upscaled[4].swapaxes(0, 1), -1, 0),
    }
    for name, data in variants.items():
        channel_first = data.shape[0] == 2
        mask = np.ones(data.shape[1:] if channel_first else data.shape[:2], bool)  # spatial: gets the channel axis
        frame, _, kind = load_frame(real_frame(tmp_path / f"{name}.npz", data, mask))
        assert kind == BINARY and np.array_equal(frame > 0, small.astype(bool)), name


def test_masks_per_pixel_or_per_polarity_broadcast_like_the_datasets_code(tmp_path):
    data = np.ones((128, 256, 2), np.float32)
    per_polarity = np.ones((128, 256, 2), bool)
    per_polarity[:, :, 1] = False
    frame, _, _ = load_frame(real_frame(tmp_path / "p.npz", data, per_polarity))
    assert frame[..., 0].min() == 1 and frame[..., 1].max() == 0
    channel_first = np.ones((2, 128, 256), np.uint8)
    frame, _, _ = load_frame(real_frame(tmp_path / "c.npz", channel_first, np.zeros((1, 128, 256), np.uint8)))
    assert frame.max() == 0


@pytest.mark.parametrize("action, expected", [((0.3,), (0.3, 0.5, 0.0)), ((0.3, 0.8), (0.3, 0.8, 0.0)),
                                              ((0.3, 0.8, 0.2), (0.3, 0.8, 0.2))])
def test_short_actions_are_filled_from_the_default(tmp_path, action, expected):
    _, full, _ = load_frame(real_frame(tmp_path / "a.npz", np.zeros((128, 256, 2), np.float32), action=action))
    assert full.dtype == np.float32 and np.allclose(full, expected)


def test_the_default_action_drives_the_simulated_car_at_the_cruise_speed():
    env = LineTracking(LineTrackingConfig(d_max=100.0))  # no intervention puts the car back at rest
    env.reset(seed=0)
    for _ in range(500):  # 5 s at 100 Hz, 7.5 time constants of the drag
        info = env.step(DEFAULT_ACTION)[-1]
    assert info["speed"] == pytest.approx(CRUISE_SPEED, abs=1e-3) and info["interventions"] == 0
    assert DEFAULT_ACTION[0] == DEFAULT_ACTION[2] == 0.0


def test_event_counts_summed_over_a_block_do_not_overflow(tmp_path):
    data = np.zeros((256, 512, 2), np.uint8)
    data[:4, :4, 0] = 200  # one 4 × 4 block: 16 × 200 = 3200 events, more than a uint8 holds
    real_frame(tmp_path / "0000.npz", data)
    ((obs, _),) = load_dataset(tmp_path)
    assert obs.dtype == np.float32 and obs[0, 0, 0, 0] == 3200 and obs.sum() == 3200


def test_a_flat_folder_is_one_session_in_name_order(tmp_path):
    rng = np.random.default_rng(2)
    names = ["rec_b_0000.npz", "rec_a_0001.npz", "rec_a_0000.npz", "rec_b_0001.npz"]
    for i, name in enumerate(names):
        real_frame(tmp_path / name, time_surface(rng), action=(i / 10,))
    (tmp_path / "session.json").write_text("{}")
    ((obs, actions),) = load_dataset(tmp_path)
    assert obs.shape == (4, 64, 128, 2) and obs.dtype == np.float32
    assert np.allclose(actions[:, 0], [0.2, 0.1, 0.0, 0.3])  # rec_a_0000, rec_a_0001, rec_b_0000, rec_b_0001


def corrupt_first_member(path):
    """Flip a byte inside the first (stored, uncompressed) member's payload: its CRC-32 no longer matches."""
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 4] ^= 0xFF
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("field, value, message", [
    ("data", np.full((128, 256, 2), np.nan, np.float32),
     r"'data' has 65536 non-finite value\(s\), the first \(nan\) at index \(0, 0, 0\); expected finite numbers"),
    ("data", np.zeros((100, 256, 2), np.float32), r"'data' has shape \(100, 256, 2\), expected \(H, W, 2\) or "
                                                  r"\(2, H, W\) with H × W one of 64 × 128, 128 × 256, 256 × 512"),
    ("data", np.zeros((128, 256, 2), np.complex64),
     r"'data' has dtype complex64, expected bool or integer or floating"),
    ("filtered_owp_mask", np.ones((256, 128, 1), bool),
     r"'filtered_owp_mask' has shape \(256, 128, 1\), expected a shape that broadcasts to field "
     r"'data''s \(128, 256, 2\)"),
    ("filtered_owp_mask", np.full((128, 256, 1), 0.5), r"'filtered_owp_mask' has values in \[0.5, 0.5\], expected 0/1"),
    ("action", np.array([np.nan, 0.5]), r"'action' has 1 non-finite value\(s\), the first \(nan\) at index \(0,\)"),
    ("action", np.array([30.0]), r"'action' has steer \(index 0\) = 30, expected \[-1, 1\]"),
    ("action", np.zeros(4), r"'action' has shape \(4,\), expected \(1,\) or \(2,\) or \(3,\)"),
])
def test_bad_frame_files_are_one_line_naming_the_file_and_field(tmp_path, field, value, message):
    fields = dict(data=np.zeros((128, 256, 2), np.float32), filtered_owp_mask=np.ones((128, 256, 1), bool),
                  action=np.zeros(1))
    path = tmp_path / "frame_0007.npz"
    np.savez(path, **{**fields, field: value})
    with pytest.raises(DemoFormatError) as err:
        load_frame(path)
    line = str(err.value)
    assert "\n" not in line
    assert re.match(rf"{re.escape(str(path))}: field {message}", line), line


def test_a_crc_corrupt_member_and_a_mixed_session_name_the_file(tmp_path):
    episode = tmp_path / "episode_000.npz"
    np.savez(episode, obs=np.zeros((5, 96, 96, 3), np.uint8), action=np.zeros((5, 3), np.float32),
             reward=np.zeros(5, np.float32), track_seed=np.int64(0), driver=np.str_("{}"))
    corrupt_first_member(episode)
    crc = rf"^{re.escape(str(episode))}: field 'obs' cannot be read \(Bad CRC-32 for file 'obs\.npy'\)$"
    with pytest.raises(DemoFormatError, match=crc):
        load_episode(episode)

    session = tmp_path / "session"
    session.mkdir()
    real_frame(session / "0000.npz", np.zeros((128, 256, 2), np.uint8))
    real_frame(session / "0001.npz", np.zeros((128, 256, 2), np.float32))
    with pytest.raises(DemoFormatError, match=r"0001\.npz: field 'data' holds a time surface \(float\) but 0000\.npz's "
                                              r"holds a binary event frame, expected one kind per session"):
        load_session(session)


def test_a_folder_with_frames_and_session_folders_is_refused(tmp_path):
    real_frame(tmp_path / "0000.npz", np.zeros((128, 256, 2), np.float32))
    (tmp_path / "session_000").mkdir()
    write_frame(tmp_path / "session_000", 0, np.zeros((64, 128, 2), np.uint8), np.zeros(3))
    with pytest.raises(DemoFormatError, match=r"holds frame files and session folders \(session_000, …\)"):
        load_dataset(tmp_path)


def test_our_writer_round_trips_unfiltered_frames(tmp_path):
    frame = np.zeros((64, 128, 2), np.uint8)
    frame[5, 9, 0] = 1  # an isolated event: kept (the simulator does not filter)
    path = write_frame(tmp_path, 3, frame, np.array([0.1, 0.2, 0.3]))
    with np.load(path) as f:
        assert f["data"].shape == (2, 64, 128) and f["data"].dtype == np.uint8
        assert f["filtered_owp_mask"].shape == (64, 128) and f["filtered_owp_mask"].all()
    ((obs, actions),) = load_dataset(tmp_path)
    assert obs.dtype == np.uint8 and np.array_equal(obs[0], frame) and np.allclose(actions, [[0.1, 0.2, 0.3]])


@pytest.mark.parametrize("task", ["linetracking", "carracing"])
def test_pretrain_stops_on_a_bad_demo_file_with_one_line_and_exit_code_1(tmp_path, capsys, task):
    if task == "linetracking":
        bad = real_frame(tmp_path / "0000.npz", np.zeros((128, 256, 2), np.float32), action=(np.nan,))
        field = "action"
    else:
        bad = tmp_path / "episode_000.npz"
        np.savez(bad, obs=np.zeros((5, 96, 96, 3), np.uint8), action=np.zeros((5, 3), np.float32),
                 reward=np.zeros(5, np.float32), track_seed=np.int64(0), driver=np.str_("{}"))
        corrupt_first_member(bad)
        field = "obs"
    with pytest.raises(SystemExit) as exit_:
        pretrain_cmd.main(["--all-cores", "--task", task, "--demos", str(tmp_path), "--cell", "lru",
                           "--out", str(tmp_path / "m.eqx")])
    err = capsys.readouterr().err
    assert exit_.value.code == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert re.fullmatch(rf"\S+: {re.escape(str(bad))}: field '{field}' [^\n]+\n", err), err  # prog: file: field …


def test_pretrain_stops_on_demonstrations_shorter_than_a_window_with_one_line(tmp_path, capsys):
    for t in range(6):
        real_frame(tmp_path / f"{t:06d}.npz", np.zeros((64, 128, 2), np.uint8), action=(0.0,))
    with pytest.raises(SystemExit) as exit_:
        pretrain_cmd.main(["--all-cores", "--task", "linetracking", "--demos", str(tmp_path), "--cell", "lru",
                           "--seq-len", "8", "--out", str(tmp_path / "m.eqx")])
    err = capsys.readouterr().err
    assert exit_.value.code == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert f"{tmp_path}: no training window of seq_len 8 frames: the longest of 1 demonstration(s) has 6 frames" in err


def test_a_fake_mmdvs_lf_recording_in_the_real_layout_pretrains(tmp_path):
    """A flat folder of 128 × 256 float time surfaces with (H, W, 1) masks and steering-only actions."""
    rng = np.random.default_rng(3)
    demos = tmp_path / "extracted"
    demos.mkdir()
    for t in range(40):
        real_frame(demos / f"{t:06d}.npz", time_surface(rng), mask=rng.random((128, 256, 1)) < 0.9,
                   action=(np.sin(t / 5) * 0.5,))
    ckpt = tmp_path / "bc.eqx"
    pretrain_cmd.main(["--all-cores", "--task", "linetracking", "--demos", str(demos), "--cell", "lru", "--hidden", "4",
                       "--latent", "4", "--epochs", "1", "--seq-len", "8", "--batch-size", "2", "--no-keep-best",
                       "--val-fraction", "0.2", "--out", str(ckpt), "--history", str(tmp_path / "history.json")])
    spec, _, meta = load_model(ckpt, expect={"cell": "lru", "obs_shape": (64, 128, 2)})
    history = json.loads((tmp_path / "history.json").read_text())
    assert meta["demos"] == str(demos) and len(history) == 1
    assert np.isfinite(history[0]["train_loss"]) and np.isfinite(history[0]["val_loss"])
