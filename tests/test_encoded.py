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


def network(cell, options, key=0, out=OUT):
    k_enc, k_net = jax.random.split(jax.random.PRNGKey(key))
    encoder = ConvEncoder(FRAME, LATENT, key=k_enc, channels=(3, 4, 4))
    encoder = jax.tree.map(lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a, encoder)
    return encoded(encoder, build_network(cell, LATENT, HIDDEN, out, k_net, options, jnp.float64), FRAME)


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


def agent_for(cell, options, score, rho):
    from rtrrl.agent import Agent, AgentConfig
    from rtrrl.optim import Optimizer, Schedule

    frozen = Optimizer(Schedule(0.0))
    config = AgentConfig(gamma=0.9, lambda_actor=0.8, lambda_critic=0.7, actor_optimizer=frozen,
                         critic_optimizer=frozen, penalty=0.0, noise_correlation=rho, score=score)
    return Agent.create(LATENT, [-1.0, 0.0], [1.0, 2.0], cell=cell, hidden_size=HIDDEN, config=config, **options)


#: Every cell once, both scores, and AR(1) noise (whose term through step t − 1 reaches θ only).
TUNED_CASES = [("lrcssm", {}, "textbook", 0.8), ("ctrnn", {"rule": "rtrl"}, "textbook", 0.8),
               ("lru", {}, "reparam", 0.0)]


@pytest.mark.parametrize("cell,options,score,rho", TUNED_CASES,
                         ids=["lrcssm-correlated", "ctrnn-correlated", "lru-reparam"])
def test_a_tuned_encoders_eligibility_traces_are_discounted_truncated_gradients(cell, options, score, rho):
    """The agent with `EncodedNet` networks: e = Σ_j (γλ)^{k−1−j} ∇ f_j, f_j = log π_j (actor) or v̂_j (critic),
    the encoder's part of each ∇ f_j through x_j alone (under AR(1) noise log π_j depends on z_{j−1} too: there
    only θ's); the critic tunes a copy of the actor's encoder."""
    agent = agent_for(cell, options, score, rho)
    actor = network(cell, options, key=4, out=2 * agent.policy.action_size)
    s = agent.init(jax.random.PRNGKey(0), actor=actor, dtype=jnp.float64)
    assert jnp.array_equal(s.critic.encoder.linear.weight, actor.encoder.linear.weight)
    frames = jax.random.uniform(jax.random.PRNGKey(1), (T + 1, *FRAME), jnp.float64)
    us = 0.7 * jax.random.normal(jax.random.PRNGKey(2), (T + 1, 2), jnp.float64)
    step = jax.jit(agent.step)
    s, _ = agent.begin(s, frames[0])
    for t in range(T):
        s = s._replace(u=us[t])
        s, _, _ = step(s, frames[t + 1], 0.0, jnp.bool_(False), jnp.bool_(False), frames[t + 1])

    def zs_through(model, j):
        state, zs = model.net.cell.init_state(), []
        for i in range(T):
            x = model.encoder(frames[i])
            state, z = model.net.step(state, x if i == j else jax.lax.stop_gradient(x), i == 0)
            zs.append(z)
        return zs

    def logp(model, j):
        zs = zs_through(model, j)
        if score == "reparam":
            return agent.policy.reparam_log_prob(zs[j], jax.lax.stop_gradient(agent.policy.noise(zs[j], us[j])))
        prev = max(j - 1, 0)
        return agent.policy.correlated_log_prob(zs[j], us[j], zs[prev], us[prev], rho if j > 0 else 0.0)

    e_a = e_c = None
    for j in range(T):
        g_a = jax.grad(logp)(s.actor, j)
        g_c = jax.grad(lambda m, j: zs_through(m, j)[j][0], argnums=0)(s.critic, j)
        e_a = g_a if e_a is None else jax.tree.map(lambda e, g: 0.9 * 0.8 * e + g, e_a, g_a)
        e_c = g_c if e_c is None else jax.tree.map(lambda e, g: 0.9 * 0.7 * e + g, e_c, g_c)
    for online, expected in ((s.e_actor, e_a), (s.e_critic, e_c)):
        for a, b in zip(jax.tree.leaves(online), jax.tree.leaves(expected), strict=True):
            scale = float(jnp.linalg.norm(b)) + 1e-12
            assert float(jnp.linalg.norm(a - b)) / scale <= 1e-8
    assert float(jnp.abs(s.e_actor.encoder.linear.weight).max()) > 0


def test_fine_tuning_with_a_tuned_encoder_saves_it_and_every_evaluation_drives_with_it(tmp_path):
    """`finetune.encoder: tuned` through the pipeline's stage: actor.eqx holds the tuned encoder, each lap's
    evaluation drives with the encoder of that lap (the last one's is the evaluation of actor.eqx), and the
    default leaves the encoder as cloned."""
    import dataclasses

    import numpy as np

    from rtrrl.checkpoint import load_model, save_model
    from rtrrl.config import Params
    from rtrrl.model import ModelSpec
    from rtrrl.stages import run_evaluate, run_finetune
    from rtrrl.tasks import TASKS

    with jax.enable_x64(False):
        task = TASKS["carracing"]
        spec = ModelSpec("lru", 4, task.action_scale, (96, 96, 3))
        save_model(tmp_path / "clone.eqx", spec, spec.build(jax.random.PRNGKey(0)))
        p = Params()
        env = dataclasses.replace(p.env, lap_steps=8, eval_tracks=[10001], eval_every_lap=True)
        encoders = {}
        for mode in ("tuned", "frozen"):
            f = dataclasses.replace(p.finetune, laps=2, encoder=mode, adam=True, actor_lr=1e-2, critic_lr=1e-2)
            params = dataclasses.replace(p, env=env, finetune=f)
            laps = run_finetune(params, task, "lru", 0, checkpoint=tmp_path / "clone.eqx", out=tmp_path / mode,
                                progress=False)["laps"]
            encoders[mode] = load_model(tmp_path / mode / "actor.eqx")[1].encoder
            after = run_evaluate(params, task, "lru", 0, checkpoint=tmp_path / mode / "actor.eqx",
                                 out=tmp_path / f"{mode}.json")["episodes"]
            assert laps[-1]["eval_returns"] == [e["return"] for e in after]
        cloned = load_model(tmp_path / "clone.eqx")[1].encoder
    moved = lambda enc: max(float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(enc), jax.tree.leaves(cloned),
                                                                         strict=True))
    assert moved(encoders["tuned"]) > 1e-4 and moved(encoders["frozen"]) == 0.0
