"""The policy model, knowing nothing of training: its architecture (`ModelSpec`), the one network builder,
and `BCModel` (optional frame encoder and decoder around the recurrent actor). docs/design.md § Layers.

Every recurrent network of the project (the actor, RTRRL's and PPO's critic) is built by `build_network`:
one online cell and a linear readout whose initial weights are scaled by `READOUT_SCALE` (a small first
head output: the cloned or fresh policy starts near μ = 0 and the critic near v̂ = 0).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp

from rtrrl.autoencoder import ConvEncoder, PooledDecoder
from rtrrl.networks import RecurrentNet
from rtrrl.policy import Categorical, TanhGaussian

READOUT_SCALE = 0.1


def build_network(cell: str, input_size: int, hidden: int, out_size: int, key: jax.Array, cell_options=(),
                  dtype=jnp.float32) -> RecurrentNet:
    """cell(input_size → hidden) + readout (hidden → out_size), the readout's weights × `READOUT_SCALE`;
    `cell_options` a dict or (name, value) pairs (e.g. the CT-RNN's rule)."""
    return RecurrentNet.build(cell, input_size, hidden, out_size, key=key, readout_scale=READOUT_SCALE, dtype=dtype,
                              **dict(cell_options))


class BCModel(eqx.Module):
    """Optional encoder (o → x) and decoder around the recurrent actor.

    A decoder provides `reconstruction_error(o, x)` (e.g. `rtrrl.autoencoder.PooledDecoder`). Integer
    observations are scaled by `int_scale` (1/255 for 8-bit camera frames, 1 for binary event frames).
    """

    actor: RecurrentNet
    encoder: eqx.Module | None = None
    decoder: eqx.Module | None = None
    int_scale: float = eqx.field(static=True, default=1.0 / 255.0)

    def prepare(self, obs: jax.Array) -> jax.Array:
        """Observation → float32 model input (integers scaled by `int_scale`, floats unchanged)."""
        obs = jnp.asarray(obs)
        return obs.astype(jnp.float32) * self.int_scale if jnp.issubdtype(obs.dtype, jnp.integer) else obs

    def encode(self, obs: jax.Array) -> jax.Array:
        obs = self.prepare(obs)
        return obs if self.encoder is None else self.encoder(obs)


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to rebuild a policy model: encoder/decoder (for frames) and the recurrent actor."""

    cell: str
    hidden: int
    action_scale: tuple[float, ...]  # m: the policy acts a = m ⊙ tanh(u) (rtrrl.policy)
    obs_shape: tuple[int, ...]  # (H, W, C) frames get a CNN autoencoder; (D,) vectors go in directly
    latent: int = 32
    pool: int = 4
    cell_options: dict = field(default_factory=dict)
    obs_max: float = 255.0  # integer observations are divided by this (1 for binary event frames)
    actions: int = 0  # n > 0: a categorical policy over n discrete actions (action_scale empty); 0: the tanh-Gaussian

    def __post_init__(self):
        if self.actions and len(self.action_scale):
            raise ValueError(f"a categorical model ({self.actions} actions) has no action_scale, "
                             f"got {self.action_scale}")

    @property
    def uses_frames(self) -> bool:
        return len(self.obs_shape) == 3

    @property
    def policy(self) -> TanhGaussian | Categorical:
        return Categorical(self.actions) if self.actions else TanhGaussian(tuple(self.action_scale))

    @property
    def input_size(self) -> int:
        return self.latent if self.uses_frames else int(math.prod(self.obs_shape))

    def build(self, key: jax.Array) -> BCModel:
        k_enc, k_dec, k_actor = jax.random.split(key, 3)
        actor = build_network(self.cell, self.input_size, self.hidden, self.policy.head_size, k_actor,
                              self.cell_options)
        if not self.uses_frames:
            return BCModel(actor, int_scale=1.0 / self.obs_max)
        frame = tuple(self.obs_shape)
        return BCModel(actor, ConvEncoder(frame, self.latent, key=k_enc),
                       PooledDecoder(self.latent, frame, key=k_dec, pool=self.pool), int_scale=1.0 / self.obs_max)

    def to_json(self) -> dict:
        """The fields as JSON; `actions` only for a categorical model (a continuous one's header is as before)."""
        data = asdict(self)
        if not self.actions:
            del data["actions"]
        return data

    @classmethod
    def from_json(cls, data: dict) -> ModelSpec:
        data = dict(data)
        for name in ("action_scale", "obs_shape"):
            data[name] = tuple(data[name])
        return cls(**data)
