"""LineTracking demonstrations in the file layout of the real MMDVS-LF dataset: one `.npz` per frame
(docs/design.md § Tasks).

**Reading** (`load_dataset`) accepts the real dataset's files as its code (CPS-TUWien/mmdvs,
`training_scripts/`) reads them, and ours. A session is a folder of frame files in time order by file name
(the dataset's code sorts by name); a dataset is one flat folder of frames (how the real archives extract)
or a folder of session folders. Fields of a frame file:

* `data`: bool, integer or float, values ≥ 0; channels ON, OFF; (H, W, 2) or (2, H, W) with H × W = 64k × 128k,
  k ∈ {1, 2, 4}, or the same with W and H swapped. Integer: an event frame (binary or counts); float: a time
  surface.
* `filtered_owp_mask`: bool, integer or float, 0/1: the pixels (and channels) kept by the background-activity
  filter; `data`'s spatial shape, or any shape numpy broadcasts to `data`'s, e.g. (H, W, 1).
* `action`: float or integer, (1,), (2,) or (3,): steer ∈ [−1, 1], throttle ∈ [0, 1], brake ∈ [0, 1]; missing
  ones are filled from `DEFAULT_ACTION` (straight, the throttle that holds 1 m/s, no brake).

The model sees `data * filtered_owp_mask`, as in the dataset's code (a mask of `data`'s spatial shape first gets
a channel axis of length 1), pooled over k × k blocks to the model's (64, 128, 2), the pooled value of a block B:

  * binary event frames (integer, the session's values all 0 or 1): OR, f_B = max_{p∈B} f_p: an event somewhere
    in the block, what a 64 × 128 sensor's binary frame shows; uint8 ∈ {0, 1}, the simulator's format;
  * event counts (integer, some value of the session > 1): sum, f_B = Σ_{p∈B} f_p: the block's events; float32;
  * time surfaces (float): max, f_B = max_{p∈B} f_p: the value of the block's most recent event (averaging would
    mix it with the silent pixels' zeros); float32.

A spatial shape with rows = 2 × columns, e.g. (256, 128, 2), is read as x-major (W, H) and transposed: the
dataset's resolutions are 128 × 256 and 256 × 512 (H × W), but its model code unpacks (height, width, channels)
as `W, H, C` and declares its input (256, 128, 2); which of the two its files hold is not known.
Frames come back channel-last, (T, 64, 128, 2), like every image observation in rtrrl.

**Writing** (`write_frame`) has one layout: `frame_NNNNNNN.npz` with `data` (2, 64, 128) uint8 ∈ {0, 1},
`filtered_owp_mask` (64, 128) bool, all True (the simulator applies no filter, so the loaded frame is the one
the policy saw), `action` (3,) float32. An optional `session.json` says how the session was recorded.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rtrrl.data.checked_npz import DemoFormatError, load_checked
from rtrrl.envs.line_tracking import ACTION_HIGH, ACTION_LOW, ACTION_NAMES, CarConfig

HEIGHT, WIDTH = 64, 128
SCALES = (1, 2, 4)  # k: frames of 64k × 128k pixels; the real dataset has k = 2 and 4
# filling a short action: straight, the throttle that holds the cruise speed against drag
# (v = a_max · throttle / drag: 1.5 /s · 1 m/s / 3 m/s² = 0.5), no brake
DEFAULT_ACTION = np.array([0.0, CarConfig().cruise_throttle, 0.0], np.float32)
BINARY, COUNTS, TIME_SURFACE = "a binary event frame", "event counts", "a time surface"  # what a frame holds
NUMBERS = (np.bool_, np.integer, np.floating)
SCHEMA = {
    "data": (NUMBERS, (None, None, None)),
    "filtered_owp_mask": (NUMBERS, ((None, None), (None, None, None))),
    "action": ((np.floating, np.integer), ((1,), (2,), (3,))),
}


def frame_layout(shape: tuple, path: Path) -> tuple[int, int, bool]:
    """(channel axis 0 or 2, scale k, x-major) of a `data` shape (H, W, 2), (2, H, W), (W, H, 2) or (2, W, H)."""
    for axis in (2, 0):
        if shape[axis] != 2:
            continue
        a, b = (s for i, s in enumerate(shape) if i != axis)
        for rows, cols, x_major in ((a, b, False), (b, a, True)):
            if rows % HEIGHT == 0 and rows // HEIGHT in SCALES and cols == 2 * rows:
                return axis, rows // HEIGHT, x_major
    sizes = ", ".join(f"{HEIGHT * k} × {WIDTH * k}" for k in SCALES)
    raise DemoFormatError(f"{path}: field 'data' has shape {shape}, expected (H, W, 2) or (2, H, W) with H × W one "
                          f"of {sizes} (or W × H)")


def checked_mask(mask: np.ndarray, data_shape: tuple, channel_axis: int, path: Path) -> np.ndarray:
    """The 0/1 mask, shaped to multiply `data` as the dataset's code does (a spatial mask gets the channel axis)."""
    if mask.shape == tuple(s for i, s in enumerate(data_shape) if i != channel_axis):
        mask = np.expand_dims(mask, channel_axis)
    try:
        fits = np.broadcast_shapes(mask.shape, data_shape) == data_shape
    except ValueError:
        fits = False
    if not fits:
        raise DemoFormatError(f"{path}: field 'filtered_owp_mask' has shape {mask.shape}, expected a shape that "
                              f"broadcasts to field 'data''s {data_shape}")
    if not np.isin(mask, (0, 1)).all():
        raise DemoFormatError(f"{path}: field 'filtered_owp_mask' has values in [{mask.min()}, {mask.max()}], "
                              "expected 0/1")
    return mask


def channel_last(data: np.ndarray, channel_axis: int, x_major: bool) -> np.ndarray:
    """(H, W, 2) view of `data` laid out as `frame_layout` found it."""
    frame = np.moveaxis(data, channel_axis, -1)
    return frame.swapaxes(0, 1) if x_major else frame


def pool(frame: np.ndarray, k: int, reduce) -> np.ndarray:
    """(64k, 128k, C) → (64, 128, C): `reduce` (np.sum, np.max) over each k × k block."""
    h, w, c = frame.shape
    return reduce(frame.reshape(h // k, k, w // k, k, c), axis=(1, 3))


def frame_kind(data: np.ndarray) -> str:
    """TIME_SURFACE for float data; for integer data BINARY if every value is 0/1, else COUNTS."""
    if np.issubdtype(data.dtype, np.floating):
        return TIME_SURFACE
    return BINARY if data.max(initial=0) <= 1 else COUNTS


def full_action(action: np.ndarray, path: Path) -> np.ndarray:
    """(n,) action, n ∈ {1, 2, 3} → (3,) float32 (steer, throttle, brake), entries n… from `DEFAULT_ACTION`."""
    full = np.concatenate([action.astype(np.float32), DEFAULT_ACTION[len(action):]])
    outside = (full < ACTION_LOW) | (full > ACTION_HIGH)
    if outside.any():
        d = int(np.argmax(outside))
        raise DemoFormatError(f"{path}: field 'action' has {ACTION_NAMES[d]} (index {d}) = {full[d]:g}, expected "
                              f"[{ACTION_LOW[d]:g}, {ACTION_HIGH[d]:g}]")
    return full


def load_frame(path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(pooled frame (64, 128, 2), action (3,) float32, kind) of one frame file; errors name the file and field.

    frame = pool(data ⊙ mask): a time surface max-pooled (float32), counts sum-pooled (float32), a binary
    frame sum-pooled to its number of event pixels per block (uint8, ≤ k²), which `load_session` ORs (> 0)."""
    path = Path(path)
    fields = load_checked(path, SCHEMA)
    data = fields["data"]
    channel_axis, k, x_major = frame_layout(data.shape, path)
    if data.min(initial=0) < 0:
        raise DemoFormatError(f"{path}: field 'data' has values down to {data.min()}, expected ≥ 0 (event counts "
                              "or time-surface values per polarity)")
    masked = data * checked_mask(fields["filtered_owp_mask"], data.shape, channel_axis, path)
    kind = frame_kind(data)
    pooled = pool(channel_last(masked, channel_axis, x_major), k, np.max if kind == TIME_SURFACE else np.sum)
    return pooled.astype(np.uint8 if kind == BINARY else np.float32), full_action(fields["action"], path), kind


def session_kind(files: list[Path], kinds: tuple[str, ...]) -> str:
    """The session's kind: TIME_SURFACE (every frame float), BINARY (every frame binary), else COUNTS."""
    surface = [kind == TIME_SURFACE for kind in kinds]
    if any(surface) != all(surface):
        i = surface.index(not surface[0])
        raise DemoFormatError(f"{files[i]}: field 'data' holds {kinds[i]} ({'float' if surface[i] else 'integer'}) "
                              f"but {files[0].name}'s holds {kinds[0]}, expected one kind per session")
    return COUNTS if COUNTS in kinds else kinds[0]


def frame_files(folder: Path) -> list[Path]:
    """The `.npz` files directly in `folder`, in name order (the dataset's time order)."""
    return sorted(Path(folder).glob("*.npz"), key=lambda p: p.name)


def load_session(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(frames (T, 64, 128, 2), actions (T, 3) float32) of one session folder: uint8 ∈ {0, 1} for binary event
    frames (block OR), float32 for counts (block sum) and time surfaces (block max)."""
    files = frame_files(folder)
    if not files:
        raise DemoFormatError(f"{folder}: no frame .npz files")
    frames = np.zeros((len(files), HEIGHT, WIDTH, 2), np.uint8)  # filled in place: one copy of the session
    actions = np.empty((len(files), 3), np.float32)
    kinds = []
    for t, path in enumerate(files):
        frame, actions[t], kind = load_frame(path)
        if frame.dtype == np.float32 and frames.dtype == np.uint8:  # the first float32 frame: converted once
            frames = frames.astype(np.float32)
        frames[t] = frame
        kinds.append(kind)
    if session_kind(files, tuple(kinds)) == BINARY:
        np.minimum(frames, 1, out=frames)  # block OR of the per-block event pixel counts
    return frames, actions


def session_folders(root: Path) -> list[Path]:
    """[root] if `root` holds frame files (a flat folder), else its sub-folders that do, by name."""
    root = Path(root)
    if not root.is_dir():
        raise DemoFormatError(f"{root}: dataset folder not found")
    sessions = sorted((d for d in root.iterdir() if d.is_dir() and frame_files(d)), key=lambda d: d.name)
    if frame_files(root):
        if sessions:
            raise DemoFormatError(f"{root}: holds frame files and session folders ({sessions[0].name}, …), expected "
                                  "one flat folder of frames or a folder of session folders")
        return [root]
    if not sessions:
        raise DemoFormatError(f"{root}: no frame .npz files in it or in its sub-folders")
    return sessions


def load_dataset(root: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(frames (T, 64, 128, 2), actions (T, 3))] of every session under `root` (`session_folders`)."""
    return [load_session(s) for s in session_folders(root)]


def frame_path(session: Path, index: int) -> Path:
    return Path(session) / f"frame_{index:07d}.npz"


def write_frame(session: Path, index: int, frame: np.ndarray, action: np.ndarray) -> Path:
    """Write event frame (64, 128, 2) ∈ {0, 1} and action (3,) as frame file `index` of a session folder."""
    frame = np.asarray(frame, np.uint8)
    if frame.shape != (HEIGHT, WIDTH, 2):
        raise ValueError(f"event frame must be ({HEIGHT}, {WIDTH}, 2), got {frame.shape}")
    path = frame_path(session, index)
    np.savez_compressed(path, data=np.moveaxis(frame, -1, 0), filtered_owp_mask=np.ones((HEIGHT, WIDTH), bool),
                        action=np.asarray(action, np.float32))
    return path


def write_session_info(folder: Path, info: dict) -> None:
    (Path(folder) / "session.json").write_text(json.dumps(info, indent=1, sort_keys=True))
