"""The jitted runner (rtrrl/train/jitted.py) against the host loop, its evaluation, its resume, and a short
learning check: a small RTRRL agent learns MemoryChain-4 from scratch."""

import jax
import numpy as np
import pytest

from rtrrl.agent import Agent, AgentConfig
from rtrrl.envs.cartpole import CartPole
from rtrrl.envs.functional import GymAdapter, PreviousActionReward
from rtrrl.envs.memory_chain import MemoryChain
from rtrrl.optim import Optimizer, Schedule
from rtrrl.train.jitted import Runner, evaluate, train
from rtrrl.train.online import run_online


def agent_for(env, cell="ctrnn", hidden=8, lr=1e-2, **options) -> Agent:
    adam = Optimizer(Schedule(lr), adam=True)
    config = AgentConfig(gamma=0.99, lambda_actor=0.99, lambda_critic=0.99, actor_optimizer=adam,
                         critic_optimizer=adam, entropy=1e-5, penalty=0.0)
    return Agent.for_space(env.obs_size, env.action_space, cell=cell, hidden_size=hidden, config=config, **options)


@pytest.mark.parametrize("env", [PreviousActionReward(CartPole()), MemoryChain(3)], ids=["cartpole", "memorychain"])
def test_the_scan_takes_the_host_loops_steps(env):
    """From the same seed, `run_online` on a GymAdapter and the scan see the same episodes, draw the same
    actions and end with the same agent."""
    agent, seed, steps = agent_for(env, rule="rflo"), 3, 400
    state = agent.init(jax.random.PRNGKey(seed))
    compiled = agent.compile(state)
    buffers, logs = run_online(GymAdapter(env), compiled, compiled.pack(state), steps=steps, seed=seed)
    host = compiled.unpack(buffers)

    runner = Runner(agent, env, chunk=steps)
    carry, log = runner.advance(runner.start(state, seed))
    done = np.asarray(log.done)
    assert len(logs) == done.sum() > 5
    np.testing.assert_array_equal([e["steps"] for e in logs], np.asarray(log.episode_length)[done])
    np.testing.assert_allclose([e["return"] for e in logs], np.asarray(log.episode_return)[done], rtol=1e-6)
    per_episode = np.split(np.asarray(log.metrics)[:, 0], np.flatnonzero(done) + 1)[:-1]  # δ_t of each episode
    np.testing.assert_allclose([e["mean_td_error"] for e in logs], [m.mean() for m in per_episode], rtol=1e-3,
                               atol=1e-6)
    np.testing.assert_array_equal(host.key, carry.agent.key)  # as many samples drawn
    nets = lambda s: jax.tree.leaves((s.actor, s.critic))
    for a, b in zip(nets(host), nets(carry.agent), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    assert float(np.abs(np.asarray(jax.tree.leaves(host.actor)[0] - jax.tree.leaves(state.actor)[0])).max()) > 1e-3


def test_evaluation_scores_each_copys_first_episode_and_counts_every_episode():
    """An actor that always plays 1 in MemoryChain-4: a copy's first episode earns 2c − 1 for its first context c,
    and the mean return is that of every context the copy drew (its reset chain, 1000 / 5 episodes)."""
    import equinox as eqx
    import jax.numpy as jnp

    from rtrrl.envs.functional import next_reset_key

    env = MemoryChain(4)
    agent = agent_for(env)
    actor = agent.new_actor(jax.random.PRNGKey(0))
    actor = eqx.tree_at(lambda n: (n.readout.weight, n.readout.bias), actor,
                        (jnp.zeros_like(actor.readout.weight), jnp.array([-30.0, 30.0])))
    key, envs = jax.random.PRNGKey(4), 6
    result = evaluate(agent.policy, actor, env, key, envs=envs, steps=1000)
    firsts, everything = [], []
    for copy_key in jax.random.split(key, envs):
        chain = jax.random.split(copy_key)[0]
        contexts = []
        for _ in range(200):
            chain, k = next_reset_key(chain)
            contexts.append(2 * int(env.reset(k)[0].context[0]) - 1)
        firsts.append(contexts[0])
        everything += contexts
    assert float(result.score) == pytest.approx(np.mean(firsts))
    assert float(result.mean_return) == pytest.approx(np.mean(everything)) and int(result.episodes) == 1200
    assert len(set(firsts)) == 2


def test_evaluation_scores_a_partial_episode_and_caps_cartpole_at_500():
    env = PreviousActionReward(CartPole())
    agent = agent_for(env, rule="rflo")
    actor = agent.new_actor(jax.random.PRNGKey(0))
    short = evaluate(agent.policy, actor, env, jax.random.PRNGKey(1), envs=4, steps=5)
    assert float(short.score) == 5.0 and int(short.episodes) == 0  # no copy ended: the partial return
    full = evaluate(agent.policy, actor, env, jax.random.PRNGKey(1), envs=4, steps=1000)
    assert int(full.episodes) >= 8 and 8.0 <= float(full.score) <= 500.0


def test_a_resumed_run_takes_the_same_steps(tmp_path):
    env = MemoryChain(2)
    agent = agent_for(env, cell="lru")
    state = agent.init(jax.random.PRNGKey(0))
    runner = Runner(agent, env, chunk=100, eval_envs=2, eval_steps=20)
    whole, history = train(runner, state, 0, steps=600, eval_every=200)
    checkpoint = tmp_path / "run.npz"
    train(runner, state, 0, steps=400, eval_every=200, checkpoint=checkpoint)
    resumed, again = train(runner, state, 0, steps=600, eval_every=200, checkpoint=checkpoint)
    assert [e["score"] for e in again.evals] == [e["score"] for e in history.evals] and len(history.evals) == 3
    assert [c["mean_return"] for c in again.chunks] == [c["mean_return"] for c in history.chunks]
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)


def test_training_stops_at_the_target_or_after_the_patience():
    env = MemoryChain(2)
    runner = Runner(agent_for(env, cell="lru"), env, chunk=100, eval_envs=2, eval_steps=20)
    state = runner.agent.init(jax.random.PRNGKey(0))
    _, history = train(runner, state, 0, steps=10_000, patience=2)
    scores = [e["score"] for e in history.evals]
    first_best = scores.index(max(scores))
    assert history.stopped == "patience" and history.since_best == 2 and len(scores) == first_best + 3
    assert history.best == max(scores) and history.best_steps == history.evals[first_best]["steps"]
    _, history = train(runner, state, 0, steps=10_000, target=-1.0)
    assert history.stopped == "target" and history.steps == 100
    with pytest.raises(ValueError, match="multiple"):
        train(runner, state, 0, steps=250)


@pytest.mark.slow
@pytest.mark.parametrize("cell,options", [("ctrnn", {"rule": "rflo"}), ("lru", {})], ids=["rflo-ctrnn", "lru"])
def test_rtrrl_learns_memory_chain_4_from_scratch(cell, options):
    """The RTRRL paper's MemoryChain-4 with its Meta-RL input, a small agent (16 units): within 60,000 steps an
    evaluation's mean return over 200 episodes (sampled actions) reaches ≥ 0.9, where guessing earns 0 ± 0.07."""
    env = PreviousActionReward(MemoryChain(4))
    agent = agent_for(env, cell=cell, hidden=16, lr=1e-3, **options)
    runner = Runner(agent, env, chunk=10_000, eval_envs=10, eval_steps=100)
    _, history = train(runner, agent.init(jax.random.PRNGKey(0)), 0, steps=60_000)
    print(cell, [round(e["mean_return"], 2) for e in history.evals])
    assert max(e["mean_return"] for e in history.evals) >= 0.9
    assert all(e["episodes"] == 200 for e in history.evals)
    assert sum(c["skipped"] for c in history.chunks) == 0
