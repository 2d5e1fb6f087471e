"""The agent's eligibility traces against BPTT, and the TD error's bootstrapping rules (float64).

With learning rates 0 the parameters stay fixed, so after k transitions of one episode

    e_A = Σ_{j<k} (γλ_A)^{k−1−j} ∇θ log π(u_j | x_0..x_j),    e_C = Σ_{j<k} (γλ_C)^{k−1−j} ∇θ v̂(x_0..x_j),

where each gradient is `jax.grad` through an unrolled `lax.scan` of the plain network step.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rtrrl.agent import Agent, AgentConfig
from rtrrl.optim import Optimizer, Schedule

CELLS = [("lru", {}), ("lrcssm", {}), ("ctrnn", {"rule": "rtrl"})]
OBS, T, RESET_AT = 3, 9, 4  # transition RESET_AT ends the first episode (truncated)


@pytest.fixture(autouse=True)
def float64():
    with jax.enable_x64(True):
        yield


def frozen_agent(cell, options, gamma=0.9, lam=0.8, rho=0.0, score="textbook"):
    frozen = Optimizer(Schedule(0.0))
    config = AgentConfig(gamma=gamma, lambda_actor=lam, lambda_critic=lam * 0.9, actor_optimizer=frozen,
                         critic_optimizer=frozen, penalty=0.0, noise_correlation=rho, score=score)
    return Agent.create(OBS, [-1.0, 0.0], [1.0, 2.0], cell=cell, hidden_size=8, config=config, **options)


def unrolled(net, xs):
    """Head outputs z_0..z_{n-1} of one episode through the plain step."""
    def body(state, x):
        return net.step(state, x, False)

    _, zs = jax.lax.scan(body, net.cell.init_state(), xs)
    return zs


def bptt_eligibility(agent, actor, critic, xs, us, lam_a, lam_c, gamma):
    """Discounted sums of ∇ log π and ∇ v̂ over one episode of inputs xs and pre-squash actions us; with
    correlated noise, log π(u_j | x_0..x_j, u_{j−1}) through both z_j and z_{j−1} (no u_{−1} at j = 0)."""
    padded = jnp.zeros((T + 1, OBS), xs.dtype).at[: xs.shape[0]].set(xs)  # z_j ignores inputs after j
    rho = agent.config.noise_correlation
    padded_us = jnp.zeros((T + 1, us.shape[1]), us.dtype).at[: us.shape[0]].set(us)

    def logp(net, j, u):
        zs = unrolled(net, padded)
        if agent.config.score == "reparam":  # log π at μ_j(θ) + σ_j(θ)·ε_j, the executed noise ε_j held fixed
            eps = jax.lax.stop_gradient(agent.policy.noise(zs[j], u))
            return agent.policy.reparam_log_prob(zs[j], eps)
        prev = jnp.maximum(j - 1, 0)
        return agent.policy.correlated_log_prob(zs[j], u, zs[prev], padded_us[prev], jnp.where(j > 0, rho, 0.0))

    grad_logp = jax.jit(jax.grad(logp))
    grad_value = jax.jit(jax.grad(lambda net, j: unrolled(net, padded)[j, 0]))
    e_a = jax.tree.map(jnp.zeros_like, actor)
    e_c = jax.tree.map(jnp.zeros_like, critic)
    for j in range(xs.shape[0]):
        e_a = jax.tree.map(lambda e, g: gamma * lam_a * e + g, e_a, grad_logp(actor, j, us[j]))
        e_c = jax.tree.map(lambda e, g: gamma * lam_c * e + g, e_c, grad_value(critic, j))
    return e_a, e_c


def assert_trees_close(a, b, rtol=1e-8):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        scale = float(jnp.linalg.norm(y)) + 1e-12
        assert float(jnp.linalg.norm(x - y)) / scale <= rtol, (float(jnp.linalg.norm(x - y)), scale)


@pytest.mark.parametrize("score,rho", [("textbook", 0.0), ("textbook", 0.8), ("reparam", 0.0), ("reparam", 0.8)],
                         ids=["white", "correlated", "reparam", "reparam-correlated"])
@pytest.mark.parametrize("cell,options", CELLS, ids=[c for c, _ in CELLS])
def test_eligibility_traces_equal_discounted_bptt_gradients(cell, options, score, rho):
    """Both scores: the textbook one (u held constant) and the authors' reparameterised one."""
    agent = frozen_agent(cell, options, rho=rho, score=score)
    c = agent.config
    s = agent.init(jax.random.PRNGKey(0), dtype=jnp.float64)
    key_x, key_u = jax.random.split(jax.random.PRNGKey(1))
    xs = jax.random.normal(key_x, (T + 1, OBS), jnp.float64)
    us = 0.7 * jax.random.normal(key_u, (T + 1, 2), jnp.float64)  # the fixed action sequence
    step = jax.jit(agent.step)
    s, _ = agent.begin(s, xs[0])
    episode_start = 0
    for t in range(T):
        s = s._replace(u=us[t])
        truncated = t == RESET_AT
        # after the truncation the next episode starts at x_{t+1}
        s, _, _ = step(s, xs[t + 1], 0.0, jnp.bool_(False), jnp.bool_(truncated), xs[t + 1])
        if truncated:
            for e in jax.tree.leaves((s.e_actor, s.e_critic)):
                assert float(jnp.abs(e).max()) == 0.0, "eligibility traces must reset at an episode end"
            episode_start = t + 1
            continue
        seg = slice(episode_start, t + 1)
        e_a, e_c = bptt_eligibility(agent, s.actor, s.critic, xs[seg], us[seg], c.lambda_actor, c.lambda_critic,
                                    c.gamma)
        assert_trees_close(s.e_actor, e_a)
        assert_trees_close(s.e_critic, e_c)


def test_td_error_bootstraps_on_truncation_but_not_on_termination():
    agent = frozen_agent("lru", {}, gamma=0.9)
    s = agent.init(jax.random.PRNGKey(2), dtype=jnp.float64)
    x0, x1, x_new = jnp.ones(OBS), -jnp.ones(OBS), jnp.zeros(OBS)
    s, _ = agent.begin(s, x0)
    v0 = float(s.critic_rec.z[0])
    v1 = float(unrolled(s.critic, jnp.stack([x0, x1]))[-1, 0])
    for terminated, truncated, expected in [(False, False, 0.5 + 0.9 * v1 - v0), (False, True, 0.5 + 0.9 * v1 - v0),
                                            (True, False, 0.5 - v0)]:
        _, _, m = agent.step(s, x1, 0.5, jnp.bool_(terminated), jnp.bool_(truncated), x_new)
        np.testing.assert_allclose(float(m[0]), expected, rtol=1e-10)
