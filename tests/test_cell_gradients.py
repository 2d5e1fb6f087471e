"""Online gradients of every cell against `jax.grad` of the unrolled loss (BPTT), in float64.

Each sequence has a loss at every step, L = Σ_t ℓ(y_t, t), starts from a random (constant) state and may
contain an episode reset. The online gradient accumulates `cell.grads(...)` step by step; BPTT
differentiates a plain `lax.scan` over `cell.step`, which never touches the traces.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.cells import make_cell

EXACT_CELLS = [("ctrnn", {"rule": "rtrl"}), ("lru", {}), ("lrcssm", {"dt": 0.7})]
SIZES = [(8, 3), (16, 5), (12, 1)]  # (hidden, input)


@pytest.fixture(autouse=True)
def float64():
    with jax.enable_x64(True):
        yield


def step_loss(y, t):
    """A per-step loss that couples all output dimensions nonlinearly."""
    target = jnp.sin(0.3 * t + jnp.arange(y.shape[0]))
    return 0.5 * jnp.sum((y - target) ** 2) + jnp.sum(jnp.sin(y)) / (1.0 + t)


def random_sequence(key, T, input_size, reset_at=()):
    xs = jax.random.normal(key, (T, input_size), jnp.float64)
    resets = jnp.zeros(T, bool).at[jnp.array(reset_at, int)].set(True) if reset_at else jnp.zeros(T, bool)
    return xs, resets


def random_state(cell, key):
    """A random constant start state, so that T = 1 already exercises the recurrent terms."""
    state = cell.init_state()
    noise = 0.5 * jax.random.normal(key, (2,) + state.shape, jnp.float64)
    return noise[0] + 1j * noise[1] if jnp.iscomplexobj(state) else noise[0]


def bptt_grad(cell, state0, xs, resets):
    def total_loss(c):
        def body(state, inp):
            x, reset, t = inp
            state, y = c.step(state, x, reset)
            return state, step_loss(y, t)

        _, losses = jax.lax.scan(body, state0, (xs, resets, jnp.arange(xs.shape[0], dtype=jnp.float64)))
        return jnp.sum(losses)

    return jax.grad(total_loss)(cell)


def online_grad(cell, state0, xs, resets, t0=0):
    def body(carry, inp):
        state, traces, acc = carry
        x, reset, t = inp
        state, traces, y = cell.step_traced(state, traces, x, reset)
        g = cell.grads(state, traces, x, jax.grad(step_loss)(y, t))
        return (state, traces, jax.tree.map(jnp.add, acc, g)), None

    zero = jax.tree.map(jnp.zeros_like, cell)
    init = (state0, cell.init_traces(), zero)
    times = t0 + jnp.arange(xs.shape[0], dtype=jnp.float64)
    (_, _, acc), _ = jax.lax.scan(body, init, (xs, resets, times))
    return acc


def relative_errors(online, reference):
    leaves_o, leaves_r = jax.tree.leaves(online), jax.tree.leaves(reference)
    assert len(leaves_o) == len(leaves_r) > 0
    return [float(jnp.linalg.norm(o - r) / (jnp.linalg.norm(r) + 1e-300)) for o, r in zip(leaves_o, leaves_r)]


def make(kind, options, hidden, inputs, seed=0):
    return make_cell(kind, inputs, hidden, key=jax.random.PRNGKey(seed), dtype=jnp.float64, **options)


@pytest.mark.parametrize("kind,options", EXACT_CELLS, ids=lambda v: v if isinstance(v, str) else "")
@pytest.mark.parametrize("hidden,inputs", SIZES)
@pytest.mark.parametrize("T,reset_at", [(1, ()), (25, ()), (25, (12,))], ids=["T1", "T25", "T25-reset"])
def test_exact_rule_equals_bptt(kind, options, hidden, inputs, T, reset_at):
    cell = make(kind, options, hidden, inputs)
    k1, k2 = jax.random.split(jax.random.PRNGKey(hidden * 100 + inputs))
    xs, resets = random_sequence(k1, T, inputs, reset_at)
    state0 = random_state(cell, k2)
    reference = bptt_grad(cell, state0, xs, resets)
    assert all(float(jnp.linalg.norm(r)) > 0 for r in jax.tree.leaves(reference)), "a parameter gets no gradient"
    errors = relative_errors(online_grad(cell, state0, xs, resets), reference)
    assert max(errors) <= 1e-8, errors


@pytest.mark.parametrize("kind,options", EXACT_CELLS + [("ctrnn", {"rule": "rflo"})], ids=str)
def test_traced_step_matches_plain_step(kind, options):
    cell = make(kind, options, 8, 3)
    xs, resets = random_sequence(jax.random.PRNGKey(1), 10, 3, (4,))
    s_plain = s_traced = random_state(cell, jax.random.PRNGKey(2))
    traces = cell.init_traces()
    for x, r in zip(xs, resets):
        s_plain, y_plain = cell.step(s_plain, x, r)
        s_traced, traces, y_traced = cell.step_traced(s_traced, traces, x, r)
        np.testing.assert_allclose(y_traced, y_plain, rtol=1e-12, atol=1e-14)


def test_reset_discards_the_past():
    """After a reset, the online gradient of the next loss ignores everything before it."""
    cell = make("lru", {}, 8, 3)
    xs, resets = random_sequence(jax.random.PRNGKey(3), 6, 3, (3,))
    state0 = random_state(cell, jax.random.PRNGKey(4))
    full = online_grad(cell, state0, xs, resets)
    head = online_grad(cell, state0, xs[:3], resets[:3])
    tail = online_grad(cell, cell.init_state(), xs[3:], resets[3:], t0=3)
    errors = relative_errors(jax.tree.map(jnp.subtract, full, head), tail)
    assert max(errors) <= 1e-10


# --- RFLO --------------------------------------------------------------------------------------


@pytest.mark.parametrize("hidden,inputs", SIZES)
def test_rflo_equals_bptt_for_one_step(hidden, inputs):
    cell = make("ctrnn", {"rule": "rflo"}, hidden, inputs)
    xs, resets = random_sequence(jax.random.PRNGKey(5), 1, inputs)
    state0 = random_state(cell, jax.random.PRNGKey(6))
    errors = relative_errors(online_grad(cell, state0, xs, resets), bptt_grad(cell, state0, xs, resets))
    assert max(errors) <= 1e-8, errors


def naive_rflo(W, tau, dt, h0, xs, resets, errors_fn):
    """RFLO written out with explicit loops over units and weights (Murray 2019, eqs. for J^W, J^τ)."""
    H, Z = W.shape
    I = Z - H - 1
    h = np.array(h0, float)
    JW, Jtau = np.zeros((H, Z)), np.zeros(H)
    gW, gtau = np.zeros((H, Z)), np.zeros(H)
    for t, (x, reset) in enumerate(zip(xs, resets)):
        if reset:
            h, JW, Jtau = np.zeros(H), np.zeros((H, Z)), np.zeros(H)
        xi = np.concatenate([x, h, [1.0]])
        h_new = np.empty(H)
        for i in range(H):
            u_i = sum(W[i, j] * xi[j] for j in range(Z))
            a_i = dt / tau[i]
            h_new[i] = h[i] + a_i * (np.tanh(u_i) - h[i])
            for j in range(Z):
                JW[i, j] = (1 - a_i) * JW[i, j] + a_i * (1 - np.tanh(u_i) ** 2) * xi[j]
            Jtau[i] = (1 - a_i) * Jtau[i] + dt / tau[i] ** 2 * (h[i] - np.tanh(u_i))
        h = h_new
        eps = errors_fn(h, t)
        for i in range(H):
            gtau[i] += eps[i] * Jtau[i]
            for j in range(Z):
                gW[i, j] += eps[i] * JW[i, j]
    assert I == len(xs[0])
    return gW, gtau


@pytest.mark.parametrize("hidden,inputs", [(8, 3), (10, 2)])
def test_rflo_equals_naive_recursion_over_a_long_sequence(hidden, inputs):
    cell = make("ctrnn", {"rule": "rflo", "dt": 0.6}, hidden, inputs)
    xs, resets = random_sequence(jax.random.PRNGKey(7), 25, inputs, (11,))
    state0 = random_state(cell, jax.random.PRNGKey(8))
    online = online_grad(cell, state0, xs, resets)
    errors_fn = lambda h, t: np.asarray(jax.grad(step_loss)(jnp.asarray(h), float(t)))
    gW, gtau = naive_rflo(np.asarray(cell.W), np.asarray(cell.tau), 0.6, state0, np.asarray(xs), resets, errors_fn)
    np.testing.assert_allclose(online.W, gW, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(online.tau, gtau, rtol=1e-9, atol=1e-12)
    # and it is an approximation: over 25 recurrent steps it differs from the true gradient
    assert max(relative_errors(online, bptt_grad(cell, state0, xs, resets))) > 1e-3
