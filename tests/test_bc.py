"""Behaviour cloning: the kept epoch and the treatment of actions on the box boundary."""

import functools
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.model import BCModel, build_network
from rtrrl.policy import TanhGaussian
from rtrrl.tasks import TASKS
from rtrrl.train.bc import BCConfig, actions_to_u, bc_targets, recording_states, train_bc, window_loss, windows

POLICY = TanhGaussian((1.0,))


def noisy_demos(seed=0, episodes=4, length=64):
    """Random inputs whose action is a noisy function of them: a small model overfits it quickly."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(episodes):
        obs = rng.normal(size=(length, 3)).astype(np.float32)
        out.append((obs, np.clip(np.tanh(obs[:, :1]) + 0.3 * rng.normal(size=(length, 1)), -0.99, 0.99)))
    return out


def val_loss(model, demos, config):
    episodes = [(o, bc_targets(POLICY, a, config.action_margin)) for o, a in demos]
    _, (obs, u, starts) = windows(episodes, config.seq_len, config.val_fraction)
    states = recording_states(model, episodes, starts)
    losses = [window_loss(model, POLICY, jnp.asarray(o), jnp.asarray(a), 0.0,
                          jax.tree.map(lambda s, i=i: s[i], states))[0]
              for i, (o, a) in enumerate(zip(obs, u))]
    return float(np.mean(losses))


def test_keep_best_returns_the_epoch_with_the_lowest_validation_loss():
    demos = noisy_demos()
    actor = build_network("lru", 3, 32, 2, jax.random.PRNGKey(0))
    config = BCConfig(epochs=25, lr=3e-2, seq_len=16, batch_size=2, val_fraction=0.25)
    last, history = train_bc(BCModel(actor), POLICY, demos, config, key=jax.random.PRNGKey(1))
    best, history_best = train_bc(BCModel(actor), POLICY, demos, replace(config, keep_best=True),
                                  key=jax.random.PRNGKey(1))
    losses = [row["val_loss"] for row in history]
    assert [row["val_loss"] for row in history_best] == losses  # the same run, only the kept model differs
    best_epoch = int(np.argmin(losses))
    assert best_epoch < len(losses) - 1, "the setup must overfit for this test to mean anything"
    assert [row.get("best", False) for row in history_best] == [e == best_epoch for e in range(len(losses))]
    np.testing.assert_allclose(val_loss(best, demos, config), losses[best_epoch], rtol=1e-5)
    np.testing.assert_allclose(val_loss(last, demos, config), losses[-1], rtol=1e-5)


PEDAL_BOX = ((-1.0, 0.0, 0.0), (1.0, 1.0, 1.0))  # CarRacing's: steer, gas, brake


@functools.cache  # one fit per censoring, shared by the tests below
def fit_pedal_demos(censor: tuple[str, ...] = ()):
    """BC on demos whose gas is exactly 0 in 57 % of the frames, at random (as the old scripted CarRacing
    driver's), brake never pressed; returns (policy, head outputs z along the first demo, all actions)."""
    rng = np.random.default_rng(0)
    demos = []
    for _ in range(4):
        obs = rng.normal(size=(128, 3)).astype(np.float32)
        steer = 0.5 * np.tanh(obs[:, 0])
        gas = np.where(rng.random(128) < 0.57, 0.0, 0.5)
        demos.append((obs, np.stack([steer, gas, np.zeros(128)], axis=1).astype(np.float32)))
    policy = TanhGaussian.for_box(*PEDAL_BOX)
    actor = build_network("lru", 3, 16, 6, jax.random.PRNGKey(0))
    config = BCConfig(epochs=60, lr=1e-2, seq_len=32, batch_size=4, val_fraction=0.0,
                      censor_low=TASKS["carracing"].censor_low(censor))
    model, _ = train_bc(BCModel(actor), policy, demos, config, key=jax.random.PRNGKey(1))
    _, zs = jax.lax.scan(lambda s, x: model.actor.step(s, x), model.actor.cell.init_state(), jnp.asarray(demos[0][0]))
    return policy, zs, demos


def test_a_pedal_at_rest_in_most_frames_gives_a_mode_near_the_demonstrated_mean():
    """Squashed onto the environment's [0, 1] box, a pedal at rest (0) is the boundary: atanh sends it to −∞
    (the margin), the fit drags μ far below the box and the mode barely presses the pedal. On the symmetric
    box a pedal at rest is u = 0."""
    policy, zs, demos = fit_pedal_demos()
    modes = np.asarray(jax.vmap(policy.mode)(zs))
    demonstrated = np.concatenate([a for _, a in demos])
    assert abs(modes[:, 1].mean() - demonstrated[:, 1].mean()) < 0.05, (modes[:, 1].mean(), demonstrated[:, 1].mean())
    assert abs(modes[:, 2].mean()) < 0.05, modes[:, 2].mean()  # brake never pressed: the mode does not press it either
    assert np.mean(np.abs(modes[:, 0] - demos[0][1][:, 0])) < 0.2  # and the steering that the input explains


def applied_samples(policy, zs, n=64):
    """What the environment applies for n samples per frame: m·tanh(u) clipped to its box, (n·T, A)."""
    keys = jax.random.split(jax.random.PRNGKey(7), n)
    u = jax.vmap(lambda k: jax.vmap(policy.sample)(jax.random.split(k, len(zs)), zs))(keys)
    return np.clip(np.asarray(policy.squash(u)).reshape(-1, zs.shape[1] // 2), *PEDAL_BOX)


def test_censored_bc_rests_the_pedals_the_demonstrator_rested_in_the_sampled_policy():
    """A pedal at rest is every u ≤ 0 to the environment. Fitted as the point u = 0, half the samples press
    the never-pressed brake (the sampled clone brakes all the time); fitted as the event u ≤ 0 (censored),
    the samples press it rarely, and the sampled gas keeps the demonstrated mean."""
    demonstrated = np.concatenate([a for _, a in fit_pedal_demos()[2]])
    plain = applied_samples(*fit_pedal_demos()[:2])
    censored = applied_samples(*fit_pedal_demos(("gas", "brake"))[:2])
    assert np.mean(plain[:, 2] > 0) > 0.3, np.mean(plain[:, 2] > 0)  # the failure that this option fixes
    assert np.mean(censored[:, 2] > 0) < 0.05, np.mean(censored[:, 2] > 0)
    assert abs(censored[:, 1].mean() - demonstrated[:, 1].mean()) < 0.05, (
        censored[:, 1].mean(), demonstrated[:, 1].mean())


def test_censoring_only_the_brake_rests_it_and_keeps_the_gas_mode_at_the_demonstrated_mean():
    """A gas at rest in 57 % of the frames, censored, moves the mode's gas to the median (0: the mode never
    accelerates); censoring only the never-pressed brake rests the brake in the samples and leaves the gas's
    mode at the demonstrated mean."""
    demonstrated = np.concatenate([a for _, a in fit_pedal_demos()[2]])
    policy, zs, _ = fit_pedal_demos(("brake",))
    modes = np.asarray(jax.vmap(policy.mode)(zs))
    both = np.asarray(jax.vmap(policy.mode)(fit_pedal_demos(("gas", "brake"))[1]))
    assert np.clip(both[:, 1], 0, 1).mean() < 0.5 * demonstrated[:, 1].mean()  # what censoring the gas does
    assert abs(modes[:, 1].mean() - demonstrated[:, 1].mean()) < 0.05, (modes[:, 1].mean(), demonstrated[:, 1].mean())
    assert np.mean(applied_samples(policy, zs)[:, 2] > 0) < 0.05


def test_censoring_names_the_dimensions_of_the_task():
    assert TASKS["carracing"].censor_low(()) is None
    assert TASKS["carracing"].censor_low(("brake",)) == (-1.0, -1.0, 0.0)
    assert TASKS["linetracking"].censor_low(("brake",)) is None  # its policy steers: nothing to censor
    with pytest.raises(ValueError, match=r"unknown action dimension\(s\) \['throttle'\].*'gas'"):
        TASKS["carracing"].censor_low(("throttle",))


def test_a_shifted_window_is_one_translation_of_all_its_frames():
    from rtrrl.train.bc import shifted

    obs = np.random.default_rng(0).integers(0, 255, (3, 12, 10, 3), dtype=np.uint8)
    padded = np.pad(obs, ((0, 0), (2, 2), (2, 2), (0, 0)), mode="edge")
    offsets = set()
    for k in range(12):
        out = np.asarray(shifted(jnp.asarray(obs), 2, jax.random.PRNGKey(k)))
        hits = [(dy, dx) for dy in range(5) for dx in range(5)
                if np.array_equal(out, padded[:, dy:dy + 12, dx:dx + 10])]
        assert hits, "every frame of the window moves by the same offset, within ± shift"
        offsets.add(hits[0])
    assert len(offsets) > 3


def test_boundary_actions_sit_margin_inside_the_box():
    policy = TanhGaussian.for_box((-1.0, 0.0), (1.0, 1.0))
    u = actions_to_u(policy, np.array([[1.0, 0.0], [0.0, 0.5]]), margin=0.05)
    np.testing.assert_allclose(u, [[np.arctanh(0.95), 0.0], [0.0, np.arctanh(0.5)]], atol=1e-6)


def test_one_recording_pass_per_epoch_serves_its_validation_and_the_next_epochs_training(monkeypatch):
    from rtrrl.train import bc

    passes, real = [], bc.recording_states
    monkeypatch.setattr(bc, "recording_states", lambda *args: passes.append(len(args[2])) or real(*args))
    actor = build_network("lru", 3, 8, 2, jax.random.PRNGKey(0))
    config = BCConfig(epochs=3, lr=1e-2, seq_len=16, batch_size=2, val_fraction=0.25)
    train_bc(BCModel(actor), POLICY, noisy_demos(), config, key=jax.random.PRNGKey(1))
    assert passes == [16] * 4  # before the first epoch, then after each: 12 training and 4 validation windows


def test_recording_states_come_in_the_order_of_the_starts_and_match_the_encoder_on_whole_recordings():
    from rtrrl.autoencoder import ConvEncoder

    rng = np.random.default_rng(0)
    episodes = [(rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8), None) for n in (70, 150)]
    actor = build_network("lru", 8, 8, 2, jax.random.PRNGKey(0))
    model = BCModel(actor, ConvEncoder((16, 16, 3), 8, key=jax.random.PRNGKey(2)))
    starts = np.array([[1, 100], [0, 5], [1, 3], [0, 69], [1, 149]])
    states = recording_states(model, episodes, starts)
    for row, (e, t) in enumerate(starts):
        xs = jax.vmap(model.encode)(jnp.asarray(episodes[e][0][:t]))  # one call on the frames before t
        expected = jax.lax.scan(lambda s, x: (model.actor.step(s, x)[0], None), actor.cell.init_state(), xs)[0]
        jax.tree.map(lambda a, b, row=row: np.testing.assert_allclose(a[row], b, rtol=1e-5, atol=1e-6),
                     states, expected)
