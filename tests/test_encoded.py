"""rtrrl.encoded.EncodedNet: a frame encoder learned with the recurrent network, its gradient truncated to the
current step through the recurrence, against `jax.grad` of the unrolled network (float64)."""

import jax
import jax.numpy as jnp
import pytest

from rtrrl.autoencoder import ConvEncoder
from rtrrl.encoded import encoded
from rtrrl.model import build_network

CELLS = [("lru", {}), ("lrcssm", {}), ("ctrnn", {"rule": "rtrl"})]
FRAME, LATENT, HIDDEN, OUT, T = (24, 24, 3), 5, 6, 4, 5


@pytest.fixture(autouse=True)
def float64():
    with jax.enable_x64(True):
        yield


def network(cell, options, key=0):
    k_enc, k_net = jax.random.split(jax.random.PRNGKey(key))
    encoder = ConvEncoder(FRAME, LATENT, key=k_enc, channels=(3, 4, 4))
    encoder = jax.tree.map(lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a, encoder)
    return encoded(encoder, build_network(cell, LATENT, HIDDEN, OUT, k_net, options, jnp.float64), FRAME)


def truncated_objective(model, frames, c):
    """c · z_{T−1} of the unrolled network, the encoder's gradient only through the last input."""
    state = model.net.cell.init_state()
    for j, frame in enumerate(frames):
        x = model.encoder(frame)
        state, z = model.net.step(state, x if j == len(frames) - 1 else jax.lax.stop_gradient(x), j == 0)
    return c @ z


@pytest.mark.parametrize("cell,options", CELLS, ids=[c for c, _ in CELLS])
def test_the_online_gradient_is_bptt_for_the_network_and_the_last_steps_for_the_encoder(cell, options):
    model = network(cell, options)
    frames = jax.random.uniform(jax.random.PRNGKey(1), (T, *FRAME), jnp.float64)
    c = jax.random.normal(jax.random.PRNGKey(2), (OUT,), jnp.float64)
    state, traces, plain = model.init_state(), model.init_traces(), model.init_state()
    for j in range(T):
        state, traces, z = model.step_traced(state, traces, frames[j], j == 0)
        plain, plain_z = model.step(plain, frames[j], j == 0)
        assert jnp.allclose(plain_z, z)
    online = model.grads(state, traces, frames[-1], c, model.feedback_matrix(jax.random.PRNGKey(3)))
    expected = jax.grad(truncated_objective)(model, frames, c)
    for a, b in zip(jax.tree.leaves(online), jax.tree.leaves(expected), strict=True):
        assert jnp.allclose(a, b, rtol=1e-8, atol=1e-12), (a, b)
    assert any(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(online.encoder))
    untraced = model.grads(state, traces, frames[-1], c, None, through_input=False)
    assert all(float(jnp.abs(g).max()) == 0 for g in jax.tree.leaves(untraced.encoder))
    for a, b in zip(jax.tree.leaves(untraced.net), jax.tree.leaves(expected.net), strict=True):
        assert jnp.allclose(a, b, rtol=1e-8, atol=1e-12)
