"""CNN autoencoder for image observations (docs/design.md § Models).

Encoder: frame (H, W, C) in [0, 1], standardised per frame → three stride-2 4×4 convolutions (ReLU, He
scaling) → flatten → Linear → normalised across the latent → tanh → x ∈ (−1, 1)^D. Without the
standardisation and normalisation the latent of CarRacing frames varied by < 1 % between frames at
initialisation and behaviour cloning learned a constant action. Decoder: x → MLP → the frame average-pooled
by `pool` (sigmoid output).

The decoder reconstructs a `pool`×-downsampled frame (24×24 for 96×96 with pool 4) with a small MLP
instead of transposed convolutions at full resolution: the reconstruction term only has to shape the
latent, and at full resolution the decoder made an epoch of 3,000 frames take ≈ 75 s instead of ≈ 12 s
on 2 CPU cores (docs/design.md § Compute).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


def _conv_out(size: int, kernel: int = 4, stride: int = 2) -> int:
    return (size - kernel) // stride + 1


class ConvEncoder(eqx.Module):
    convs: tuple[eqx.nn.Conv2d, ...]
    linear: eqx.nn.Linear

    def __init__(self, frame_shape: tuple[int, int, int], latent: int, *, key, channels=(16, 32, 32)):
        h, w, c = frame_shape
        keys = jax.random.split(key, len(channels) + 1)
        convs, c_in = [], c
        for k, c_out in zip(keys, channels):
            conv = eqx.nn.Conv2d(c_in, c_out, 4, stride=2, key=k)
            he = jnp.sqrt(6.0)  # Equinox draws U(±1/√fan_in); He scaling keeps ReLU activations O(1)
            convs.append(eqx.tree_at(lambda m: m.weight, conv, conv.weight * he))
            c_in, h, w = c_out, _conv_out(h), _conv_out(w)
        self.convs = tuple(convs)
        self.linear = eqx.nn.Linear(c_in * h * w, latent, key=keys[-1])

    def __call__(self, frame: jax.Array) -> jax.Array:
        frame = (frame - jnp.mean(frame)) / (jnp.std(frame) + 1e-3)  # per-frame standardisation
        y = jnp.moveaxis(frame, -1, 0)  # (C, H, W)
        for conv in self.convs:
            y = jax.nn.relu(conv(y))
        v = self.linear(y.ravel())
        return jnp.tanh((v - jnp.mean(v)) / (jnp.std(v) + 1e-6))  # normalised, so the latent is O(1)


def pooled(frame: jax.Array, pool: int) -> jax.Array:
    """Average-pool an (H, W, C) frame by `pool` in both directions."""
    h, w, c = frame.shape
    return frame.reshape(h // pool, pool, w // pool, pool, c).mean(axis=(1, 3))


class MLPDecoder(eqx.Module):
    hidden: eqx.nn.Linear
    out: eqx.nn.Linear
    target_shape: tuple[int, int, int] = eqx.field(static=True)

    def __init__(self, latent: int, target_shape: tuple[int, int, int], *, key, width: int = 256):
        k1, k2 = jax.random.split(key)
        self.hidden = eqx.nn.Linear(latent, width, key=k1)
        self.out = eqx.nn.Linear(width, target_shape[0] * target_shape[1] * target_shape[2], key=k2)
        self.target_shape = tuple(target_shape)

    def __call__(self, x: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(self.out(jax.nn.relu(self.hidden(x)))).reshape(self.target_shape)


class PooledDecoder(eqx.Module):
    """Decoder whose loss target is the pooled frame: `reconstruction_error(frame, x)`."""

    mlp: MLPDecoder
    pool: int = eqx.field(static=True)

    def __init__(self, latent: int, frame_shape: tuple[int, int, int], *, key, pool: int = 4):
        h, w, c = frame_shape
        if h % pool or w % pool:
            raise ValueError(f"frame {frame_shape} is not divisible by pool {pool}")
        self.mlp = MLPDecoder(latent, (h // pool, w // pool, c), key=key)
        self.pool = pool

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.mlp(x)

    def reconstruction_error(self, frame: jax.Array, x: jax.Array) -> jax.Array:
        return jnp.mean((self(x) - pooled(frame, self.pool)) ** 2)
