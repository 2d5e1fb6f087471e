"""What does a clone's frozen encoder see of the line? A linear probe (a benchmark command, not a test).

    python experiments/studies/linear_probe.py \
        --checkpoints experiments/studies/archive/2026-12-24_paper-like-clones/checkpoints --out OUT

Per clone: ridge regressions from the frozen encoder's latent x_t (32 features) and from the actor's output
features y_t (the cell's output read by the heads, 64) to two labels of the car's pose at the frame: the signed
offset from the centreline (ℓ± of `rtrrl.envs.centreline`, > 0 left of the driving direction) and the heading
error (the angle from the car's heading to the centreline's direction at the nearest keypoint, > 0: the line
turns left of the car). On two sets of frames:

* **demonstration frames**: the scripted demonstrator driven again as `rtrrl.recording.record_carracing` drove it
  (tracks 0–2, noise seed `demos.driver_seed` + i, `demos.frames` frames), the actor fed the frames from its
  initial state (teacher forcing, as in behaviour cloning);
* **the clone's frames**: the clone's mode driving the evaluation tracks (what it reaches).

R² is out of sample: blocked cross-validation (blocks of `BLOCK` consecutive frames in `FOLDS` folds, so that a
test frame's neighbours are not in training), the ridge fitted on the features standardised on the training folds.
"transfer" fits on all the demonstration frames and scores on the clone's.
The first `SKIP` frames of each episode (gymnasium's zoom-in) and the frames off the road (grass only) are left
out; each ridge penalty is chosen among `ALPHAS` by the same cross-validation inside the training folds. The
table gives per cell the median over the seeds. OUT/linear_probe.json holds every clone's numbers, OUT/linear_probe.md
the table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from experiments.common import exit_unless_clones, pinned_pool
from rtrrl.cells import CELLS
from rtrrl.config import Params

SKIP = 50  # frames of the zoom-in at an episode's start
LABELS = ("offset", "heading_error")
FEATURES = ("latent", "actor")


def pose_labels(env, keypoints: np.ndarray) -> tuple[float, float]:
    """(signed centreline offset, heading error) of the car now."""
    from rtrrl.envs.carracing import car_position
    from rtrrl.envs.centreline import offsets_and_turns

    pos = car_position(env)
    (offset,), _ = offsets_and_turns(keypoints, pos[None])
    n = len(keypoints)
    nearest = int(np.argmin(np.linalg.norm(keypoints - pos, axis=1)))
    tangent = keypoints[(nearest + 1) % n] - keypoints[nearest]
    angle = env.unwrapped.car.hull.angle
    forward = np.array([-np.sin(angle), np.cos(angle)])
    heading = np.arctan2(forward[0] * tangent[1] - forward[1] * tangent[0], forward @ tangent)
    return float(offset), float(heading)


def features_along(model, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(latents (T, Z), actor output features (T, H)) of the frames fed in order from the initial state."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    @eqx.filter_jit
    def run(model, frames):
        def body(state, frame):
            x = model.encode(frame)
            state, _ = model.actor.cell.step(state, x, False)
            return state, (x, jnp.real(model.actor.cell.output(state, x)))

        return jax.lax.scan(body, model.actor.cell.init_state(), frames)[1]

    latents, actor = run(model, jnp.asarray(frames))
    return np.asarray(latents), np.asarray(actor)


def demonstration_frames(params: Params) -> list[dict]:
    """The demonstrator's episodes again: {"frames", "labels"} per track (the observations the model was cloned on)."""
    from rtrrl.envs.carracing import DEMO_SEEDS, make_carracing, track_keypoints
    from rtrrl.envs.carracing import on_road as is_on_road
    from rtrrl.envs.drivers import AverageHumanDriver

    env = make_carracing(scale=False, renderer=params.env.renderer)
    episodes = []
    for i in range(params.demos.episodes):
        obs, _ = env.reset(seed=DEMO_SEEDS[i])
        driver = AverageHumanDriver(seed=params.demos.driver_seed + i)
        driver.reset(env)
        keypoints = track_keypoints(env)
        frames, labels, on_road = [], [], []
        for _ in range(params.demos.frames):
            frames.append(obs)
            labels.append(pose_labels(env, keypoints))
            on_road.append(is_on_road(env))
            obs, _, terminated, truncated, _ = env.step(driver(env))
            if terminated or truncated:
                break
        episodes.append({"frames": np.stack(frames), "labels": np.asarray(labels), "on_road": np.asarray(on_road)})
    env.close()
    return episodes


def clone_frames(params: Params, model, spec) -> list[dict]:
    """The clone's mode on the evaluation tracks: {"frames", "labels"} per track."""
    import equinox as eqx

    from rtrrl.envs.carracing import make_carracing, track_keypoints
    from rtrrl.envs.carracing import on_road as is_on_road

    @eqx.filter_jit
    def act(model, state, obs, reset):
        state, z = model.actor.step(state, model.encode(obs), reset)
        return state, spec.policy.mode(z)

    env = make_carracing(params.env.penalty_k, renderer=params.env.renderer, max_episode_steps=params.env.lap_steps)
    episodes = []
    for track in params.env.eval_tracks:
        obs, _ = env.reset(seed=track)
        keypoints = track_keypoints(env)
        state, frames, labels, on_road = model.actor.cell.init_state(), [], [], []
        for t in range(params.env.lap_steps):
            frames.append(obs)
            labels.append(pose_labels(env, keypoints))
            on_road.append(is_on_road(env))
            state, action = act(model, state, obs, t == 0)
            obs, _, terminated, truncated, _ = env.step(np.asarray(action))
            if terminated or truncated:
                break
        episodes.append({"frames": np.stack(frames), "labels": np.asarray(labels), "on_road": np.asarray(on_road)})
    env.close()
    return episodes


ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0)  # ridge penalties per frame, chosen inside the training folds


def ridge_r2(train_x, train_y, test_x, test_y, alpha: float = 1e-2) -> float:
    """Out-of-sample R² of a ridge regression (features standardised on the training set, penalty α per frame)."""
    mu, sd = train_x.mean(0), train_x.std(0)
    sd = np.maximum(sd, 1e-2 * np.median(sd) + 1e-8)  # a feature that barely moves in training is not magnified
    a, b = (train_x - mu) / sd, (test_x - mu) / sd
    a1, b1 = np.hstack([a, np.ones((len(a), 1))]), np.hstack([b, np.ones((len(b), 1))])
    reg = alpha * len(a) * np.eye(a1.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(a1.T @ a1 + reg, a1.T @ train_y)
    residual = test_y - b1 @ w
    return float(1.0 - np.sum(residual**2) / np.sum((test_y - test_y.mean()) ** 2))


BLOCK, FOLDS = 100, 5  # cross-validation over blocks of consecutive frames: block b is in fold b mod FOLDS


def _stack(episodes: list[dict], key: str, label: int):
    return np.vstack([e[key] for e in episodes]), np.concatenate([e["labels"][:, label] for e in episodes])


def _folds(episodes: list[dict]) -> np.ndarray:
    """The fold of every frame of `episodes` (stacked): its block of `BLOCK` consecutive frames, mod `FOLDS`."""
    blocks, first = [], 0
    for e in episodes:
        n = len(e["labels"])
        blocks.append(first + np.arange(n) // BLOCK)
        first += -(-n // BLOCK)
    return np.concatenate(blocks) % FOLDS


def blocked_r2(x, y, folds, alpha=None) -> float:
    """The mean over the folds of the out-of-sample R², each ridge penalty chosen among `ALPHAS` by the same
    blocked cross-validation inside the training folds (None), or `alpha`."""
    scores = []
    for f in np.unique(folds):
        train, test = folds != f, folds == f
        a = alpha if alpha is not None else max(ALPHAS, key=lambda al: blocked_r2(x[train], y[train], folds[train], al))
        scores.append(ridge_r2(x[train], y[train], x[test], y[test], a))
    return float(np.mean(scores))


def cross_validated(episodes: list[dict], key: str, label: int) -> float:
    """Blocked cross-validated R² over the frames of `episodes`."""
    return blocked_r2(*_stack(episodes, key, label), _folds(episodes))


def transfer_r2(train: list[dict], test: list[dict], key: str, label: int) -> float:
    """R² on `test`'s frames of the ridge fitted on `train`'s (penalty chosen by blocked cross-validation there)."""
    x, y = _stack(train, key, label)
    folds = _folds(train)
    alpha = max(ALPHAS, key=lambda a: blocked_r2(x, y, folds, a))
    return ridge_r2(x, y, *_stack(test, key, label), alpha)


def probe_one(cell: str, seed: int, checkpoint: Path, params: Params, demos: list[dict]) -> dict:
    from rtrrl.checkpoint import load_model

    spec, model, _ = load_model(checkpoint, expect={"cell": cell})
    sets = {"demonstration": demos, "clone": clone_frames(params, model, spec)}
    featured = {}
    for name, episodes in sets.items():
        featured[name] = []
        for e in episodes:
            latent, actor = features_along(model, e["frames"])
            keep = np.arange(len(latent)) >= SKIP
            keep &= e["on_road"]  # off the road a frame shows grass: nothing of the line to read
            featured[name].append({"latent": latent[keep], "actor": actor[keep], "labels": e["labels"][keep]})
    row = {"cell": cell, "seed": seed, "frames": {k: sum(len(e["labels"]) for e in v) for k, v in featured.items()},
           "label_std": {k: np.concatenate([e["labels"] for e in v]).std(0).tolist() for k, v in featured.items()}}
    for i, label in enumerate(LABELS):
        for key in FEATURES:
            for name in sets:
                row[f"{name}/{key}/{label}"] = cross_validated(featured[name], key, i)
            row[f"transfer/{key}/{label}"] = transfer_r2(featured["demonstration"], featured["clone"], key, i)
    return row


def table(rows: list[dict], cells: list[str]) -> list[str]:
    columns = [f"{name}/{key}/{label}" for label in LABELS for key in FEATURES
               for name in ("demonstration", "clone", "transfer")]
    lines = ["| cell | " + " | ".join(c.replace("/", ", ") for c in columns) + " |", "|---|" + "---|" * len(columns)]
    for cell in cells:
        mine = [r for r in rows if r["cell"] == cell]
        if mine:
            lines.append(f"| {cell} | " + " | ".join(f"{np.median([r[c] for r in mine]):.2f}" for c in columns) + " |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", nargs="+", choices=sorted(CELLS), default=["ctrnn", "lru", "lrcssm"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--checkpoints", type=Path, required=True, help="the clones, CELL_SEED.eqx")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--jobs", type=int, default=1, help="clones side by side, one core each")
    args = parser.parse_args(argv)
    exit_unless_clones(parser, args.checkpoints, args.cells, args.seeds)
    started, params = time.perf_counter(), Params()
    args.out.mkdir(parents=True, exist_ok=True)
    with pinned_pool(1) as pool:  # the demonstrations once, on a pinned core
        demos = pool.submit(demonstration_frames, params).result()
    with pinned_pool(args.jobs) as pool:
        futures = [pool.submit(probe_one, c, s, args.checkpoints / f"{c}_{s}.eqx", params, demos)
                   for c in args.cells for s in args.seeds]
        rows = [f.result() for f in futures]
    lines = table(rows, args.cells)
    wall = time.perf_counter() - started
    (args.out / "linear_probe.json").write_text(json.dumps({"rows": rows, "wall_seconds": wall}, indent=1))
    (args.out / "linear_probe.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wall time {wall / 60:.1f} min")


if __name__ == "__main__":
    main()
