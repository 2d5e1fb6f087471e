"""The RTRRL agent (docs/design.md § The agent step): separate recurrent actor and critic, TD(λ), one update
per env step.

Per transition (o_t, a_t, r_t, o_{t+1}), with all forward passes at the current parameters:

    (h_C', J_C', v') = critic(x_{t+1}; h_C, J_C)            x = obs (or an encoding of it)
    e_C ← γ λ_C e_C + ∇θ_C v̂(h_C,t)                          through the critic's traces
    e_A ← γ λ_A e_A + ∇θ_A log π(a_t | h_A,t)                 through the actor's traces, u_t constant
    δ  = r_t + γ (1 − term) v' − v̂_t                          truncation bootstraps, termination doesn't
    θ_C ← θ_C + α_C D(δ e_C)
    θ_A ← θ_A + α_A D(δ e_A + η_H ∇H − β_π ∇KL(π_θ ‖ π_pre) − 2β (θ_A − θ_pre))
    (h_A', J_A', z') = actor(x; h_A, J_A),   u_{t+1} ~ π(· | z')

π is the agent's policy family (`rtrrl.policy`): the tanh-Gaussian u ~ N(μ(z), σ(z)) for a box of actions, or
the categorical softmax(z) over discrete ones (`Agent.for_space` picks it); the agent sees only the family's
interface (its score, entropy, KL, sample and the action it maps u to).

With `noise_correlation` ρ > 0 the exploration noise is AR(1) within an episode (u = μ + σ ε, ε_{t+1} =
ρ ε_t + √(1 − ρ²) ξ): a steering deviation lasts ≈ 1/(1 − ρ) steps instead of one. Then π(u_t | h_t, u_{t−1})
depends on z_{t−1} too, and ∇θ_A log π is the sum of the scores through both steps' traces: still the exact
score of the episode's action sequence (tests/test_agent_traces.py against BPTT).

With `score="reparam"` (the authors' code) e_A accumulates ∇θ_A log π(μ_t(θ) + σ_t(θ) ε_t | h_A,t) instead, the
executed sample's noise ε_t = (u_t − μ_t)/σ_t held fixed (`TanhGaussian.reparam_log_prob`; under AR(1) noise its
residual is fixed too, so it flows through step t's traces alone). With an `EncodedNet` actor
(`rtrrl.encoded`) the networks take frames and tune their encoders (the critic a copy of the actor's), the
encoder's gradient truncated to the current step.

The anchor term (β_π > 0) keeps the behaviour, not only the parameters, near the clone: π_pre is the
pretrained actor run on the same inputs with its own recurrent state, and KL is taken per step at h_A,t.

At an episode end (term or trunc) the eligibility traces are cleared, and the actor and critic restart
from x_start (the new episode's first observation) with fresh states and traces. A step whose update
makes anything non-finite is skipped and counted; a non-finite recurrent state or trace also restarts
both networks at x_start (states can overflow while the parameters stay finite); after `max_skips` skips
in a row the parameters return to the last good snapshot (taken at every clean episode end) and all
states and traces reset.

`Agent.step` runs in three phases: `td_update` proposes the new parameters, optimiser states and traces
(`Proposal`); the guard (`rtrrl.guard.FiniteGuard`) keeps or rejects them; `continue_or_restart` advances
both networks. `Agent` is static configuration; `AgentState` is one PyTree; `Agent.compile` gives the
per-step functions over flat buffers (two arrays in, two out) that the fine-tuning loop calls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rtrrl.encoded import EncodedNet, encoded
from rtrrl.flat import Buffers, Flattener
from rtrrl.guard import FiniteGuard, GuardState, all_finite
from rtrrl.model import build_network
from rtrrl.networks import RecurrentNet
from rtrrl.optim import Optimizer, Schedule
from rtrrl.policy import Categorical, TanhGaussian, policy_for_space

PyTree = Any

#: Names of the per-step metrics vector returned by `step`.
#: The first per-step metrics of every agent; `Agent.metric_names` appends σ per action dimension.
STEP_METRICS = ("td_error", "value", "entropy", "skipped", "restored", "lr_actor", "done", "param_distance")
#: The actor's gradient of log π: "textbook", the score ∇θ log π(u_t | h_t) with the sample u_t held constant, or
#: "reparam", the authors': ∇θ log π(μ_t(θ) + σ_t(θ)·ε_t | h_t) with the executed sample's noise ε_t held fixed
#: (`TanhGaussian.reparam_log_prob`).
SCORES = ("textbook", "reparam")


@dataclass(frozen=True)
class AgentConfig:
    """RTRRL hyperparameters; defaults are the paper's fine-tuning table."""

    gamma: float = 0.99
    lambda_actor: float = 0.95
    lambda_critic: float = 0.95
    actor_optimizer: Optimizer = Optimizer(Schedule(1e-6))
    critic_optimizer: Optimizer = Optimizer(Schedule(1e-5))
    entropy: float = 0.0
    anchor: float = 0.0  # β_π of −β_π ∇KL(π_θ(·|h_t) ‖ π_pre(·|h_pre,t)): the pretrained actor as a behaviour anchor
    penalty: float = 1e-5
    sigma_max: float | None = None  # the behaviour policy's σ cap while fine-tuning (None: the model's σ_max)
    # ρ of the behaviour policy's AR(1) exploration noise (0: white; `TanhGaussian._correlated`)
    noise_correlation: float = 0.0
    score: str = "textbook"  # the actor's ∇ log π: of the sample taken (u constant), or "reparam" (the authors')
    max_skips: int = 10

    def __post_init__(self):
        for name in ("gamma", "lambda_actor", "lambda_critic"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("entropy", "anchor", "penalty"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        FiniteGuard(self.max_skips)  # raises for max_skips < 1
        if self.sigma_max is not None and not self.sigma_max > 0.0:
            raise ValueError(f"sigma_max must be > 0, got {self.sigma_max}")
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ValueError(f"noise_correlation must be in [0, 1), got {self.noise_correlation}")
        if self.score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {self.score!r}")


class Recurrent(NamedTuple):
    """One network's online quantities at time t."""

    state: PyTree
    traces: PyTree
    x: jax.Array  # the input that produced `state` (direct output gradients need it)
    z: jax.Array  # the head output at time t


class Previous(NamedTuple):
    """The actor's previous step, which correlated exploration noise conditions on: its online quantities, its
    pre-squash action, and 1.0 where it belongs to the current episode (0.0 at an episode's first step)."""

    rec: Recurrent
    u: jax.Array
    valid: jax.Array


class AgentState(NamedTuple):
    actor: RecurrentNet
    critic: RecurrentNet
    actor_pre: RecurrentNet  # θ_pre of the parameter-change penalty
    good: tuple[RecurrentNet, RecurrentNet]  # last good parameters
    actor_feedback: jax.Array | None
    critic_feedback: jax.Array | None
    actor_rec: Recurrent
    critic_rec: Recurrent
    reference_rec: Recurrent | None  # the pretrained actor on the same inputs (traces None); None without an anchor
    e_actor: RecurrentNet
    e_critic: RecurrentNet
    opt_actor: PyTree
    opt_critic: PyTree
    u: jax.Array  # the policy's sample of the current action (tanh-Gaussian: pre-squash; categorical: the index)
    previous: Previous | None  # the actor's step t − 1; None with white noise (noise_correlation 0)
    key: jax.Array
    step: jax.Array  # int32: updates applied so far
    guard: GuardState  # skips of non-finite updates, restores of the good parameters

    @property
    def skips_in_row(self) -> jax.Array:
        return self.guard.skips_in_row

    @property
    def skips_total(self) -> jax.Array:
        return self.guard.skips_total

    @property
    def restores(self) -> jax.Array:
        return self.guard.restores


class Learned(NamedTuple):
    """The part of the state one update changes and the guard keeps or rejects as a whole."""

    actor: RecurrentNet
    critic: RecurrentNet
    opt_actor: PyTree
    opt_critic: PyTree
    e_actor: RecurrentNet
    e_critic: RecurrentNet


class Proposal(NamedTuple):
    """The TD update's result: the proposed `Learned` values, δ, v̂_t, the actor's step size, and the critic's
    continuation at x_{t+1} (at the pre-update parameters)."""

    learned: Learned
    td: jax.Array
    v_now: jax.Array
    lr_actor: jax.Array
    critic_next: Recurrent


def _zeros(tree):
    return jax.tree.map(jnp.zeros_like, tree)


def cond_or_select(pred, when_true, when_false, batch_axis: str | None = None):
    """`when_true() if pred else when_false()`, evaluating `when_true` only when it is needed.

    Unbatched this is `lax.cond`. Under `jax.vmap(..., axis_name=batch_axis)` a cond on a batched predicate
    would run both branches for every agent; here `when_true` runs only when some agent in the batch needs
    it (a psum over the batch decides), and is then selected per agent.
    """
    if batch_axis is None:
        return jax.lax.cond(pred, when_true, when_false)
    anyone = jax.lax.psum(pred.astype(jnp.int32), batch_axis) > 0
    select = lambda: jax.tree.map(lambda t, f: jnp.where(pred, t, f), when_true(), when_false())
    return jax.lax.cond(anyone, select, when_false)


def _axpy(a, x, y):
    """a·x + y over matching PyTrees."""
    return jax.tree.map(lambda xi, yi: a * xi + yi, x, y)


@dataclass(frozen=True, eq=False)
class Agent:
    """Static description of an RTRRL agent. Build with `Agent.create` (a box of actions) or `Agent.for_space`.

    `policy` is the behaviour policy, a family of `rtrrl.policy`: the model's, with σ capped at `config.sigma_max`
    when that is set (a tanh-Gaussian's).
    """

    policy: TanhGaussian | Categorical
    config: AgentConfig
    obs_size: int
    cell: str
    hidden_size: int
    cell_options: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "policy", self.policy.capped(self.config.sigma_max))
        if self.config.noise_correlation > 0.0 and not self.policy.correlated_noise:
            raise ValueError(f"noise_correlation ({self.config.noise_correlation}) needs a policy with AR(1) noise; "
                             f"{type(self.policy).__name__} has none")
        if self.config.score == "reparam" and not hasattr(self.policy, "reparam_log_prob"):
            raise ValueError(f"score 'reparam' needs a reparameterised sample; {type(self.policy).__name__} has none")

    @classmethod
    def create(cls, obs_size, low, high, *, cell="lru", hidden_size=64, config=None, **cell_options):
        """An agent with the tanh-Gaussian policy on the action box [low, high]."""
        return cls.with_policy(TanhGaussian.for_box(low, high), obs_size, cell=cell, hidden_size=hidden_size,
                               config=config, **cell_options)

    @classmethod
    def for_space(cls, obs_size, action_space, *, cell="lru", hidden_size=64, config=None, **cell_options):
        """An agent whose policy family fits the gymnasium `action_space` (`rtrrl.policy.policy_for_space`)."""
        return cls.with_policy(policy_for_space(action_space), obs_size, cell=cell, hidden_size=hidden_size,
                               config=config, **cell_options)

    @classmethod
    def with_policy(cls, policy, obs_size, *, cell="lru", hidden_size=64, config=None, **cell_options):
        return cls(policy, config or AgentConfig(), obs_size, cell, hidden_size, tuple(sorted(cell_options.items())))

    @property
    def metric_names(self) -> tuple[str, ...]:
        """Names of the step's metrics: STEP_METRICS (param_distance = ‖θ_A − θ_pre‖₂, the actor's distance from
        the pretrained one), with an anchor kl_reference (KL_t+1 of `actor_gradients`, at the new step), then the
        policy's diagnostics at the new step (tanh-Gaussian: sigma_0 … sigma_{A−1}; categorical: prob_0 …)."""
        kl = ("kl_reference",) if self.config.anchor > 0.0 else ()
        return STEP_METRICS + kl + self.policy.diagnostic_names

    @property
    def guard(self) -> FiniteGuard:
        return FiniteGuard(self.config.max_skips)

    @property
    def optimizers(self) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
        """The actor's and the critic's update rules (`rtrrl.optim.Optimizer.build`)."""
        return self.config.actor_optimizer.build(), self.config.critic_optimizer.build()

    # -- construction -----------------------------------------------------------------------------
    def new_actor(self, key, dtype=jnp.float32) -> RecurrentNet:
        return build_network(self.cell, self.obs_size, self.hidden_size, self.policy.head_size, key,
                             self.cell_options, dtype)

    def new_critic(self, key, dtype=jnp.float32) -> RecurrentNet:
        """A fresh critic (the paper's: random, with v̂ read out of its own cell)."""
        return build_network(self.cell, self.obs_size, self.hidden_size, 1, key, self.cell_options, dtype)

    def init(self, key, actor: RecurrentNet | None = None, dtype=jnp.float32) -> AgentState:
        """A fresh agent state; `actor` is a pretrained actor to fine-tune (θ_pre = its parameters)."""
        k_actor, k_critic, k_fa, k_fc, k_run = jax.random.split(key, 5)
        actor = actor if actor is not None else self.new_actor(k_actor, dtype)
        critic = self.new_critic(k_critic, dtype)
        if isinstance(actor, EncodedNet):  # a tuned encoder: the critic tunes a copy of the actor's
            critic = encoded(actor.encoder, critic, actor.frame_shape)
        blank = lambda net, traced=True: Recurrent(
            net.init_state(), net.init_traces() if traced else None, jnp.zeros(net.input_shape, dtype),
            jnp.zeros(net.out_size, dtype),
        )
        i32 = lambda v: jnp.asarray(v, jnp.int32)
        return AgentState(
            actor=actor, critic=critic, actor_pre=actor, good=(actor, critic),
            actor_feedback=actor.feedback_matrix(k_fa), critic_feedback=critic.feedback_matrix(k_fc),
            actor_rec=blank(actor), critic_rec=blank(critic),
            reference_rec=blank(actor, traced=False) if self.config.anchor > 0.0 else None,
            e_actor=_zeros(actor), e_critic=_zeros(critic),
            opt_actor=self.optimizers[0].init(actor), opt_critic=self.optimizers[1].init(critic),
            u=self.policy.blank_sample(dtype),
            previous=(Previous(blank(actor), self.policy.blank_sample(dtype), jnp.zeros((), dtype))
                      if self.config.noise_correlation > 0.0 else None),
            key=k_run,
            step=i32(0), guard=GuardState.init(),
        )

    # -- pieces of the step ---------------------------------------------------------------------
    @staticmethod
    def _advance(net: RecurrentNet, rec: Recurrent, x, reset) -> Recurrent:
        state, traces, z = net.step_traced(rec.state, rec.traces, x, reset)
        return Recurrent(state, traces, x, z)

    @staticmethod
    def _advance_untraced(net: RecurrentNet, rec: Recurrent, x, reset) -> Recurrent:
        state, z = net.step(rec.state, x, reset)
        return Recurrent(state, None, x, z)

    def _sample(self, s: AgentState, actor_rec: Recurrent, previous: Previous | None = None):
        """u_{t+1} at `actor_rec`, and the next key; with correlated noise, conditioned on `previous` (step t)."""
        key, k = jax.random.split(s.key)
        if previous is None:
            return self.policy.sample(k, actor_rec.z), key
        rho = self.config.noise_correlation * previous.valid
        return self.policy.sample_correlated(k, actor_rec.z, previous.rec.z, previous.u, rho), key

    def _action(self, u):
        a = self.policy.squash(u)
        return jnp.where(jnp.isfinite(a), a, self.policy.squash(jnp.zeros_like(u)))

    def begin(self, s: AgentState, x) -> tuple[AgentState, jax.Array]:
        """Observe the first observation of a run; returns the first action."""
        actor_rec = self._advance(s.actor, s.actor_rec, x, True)
        critic_rec = self._advance(s.critic, s.critic_rec, x, True)
        reference_rec = (None if s.reference_rec is None
                         else self._advance_untraced(s.actor_pre, s.reference_rec, x, True))
        u, key = self._sample(s, actor_rec)
        previous = None if s.previous is None else s.previous._replace(valid=jnp.zeros_like(s.previous.valid))
        s = s._replace(actor_rec=actor_rec, critic_rec=critic_rec, reference_rec=reference_rec, u=u, key=key,
                       previous=previous)
        return s, self._action(u)

    def actor_gradients(self, s: AgentState):
        """(∇θ_A log π(a_t | h_A,t), ∇θ_A (η_H H_t − β_π KL_t)) through the actor's traces, u_t held constant; the
        second is None when η_H = β_π = 0. KL_t = KL(π_θ(·|h_A,t) ‖ π_pre(·|h_pre,t)) (the family's `kl`)."""
        rec, u = s.actor_rec, jax.lax.stop_gradient(s.u)
        if self.config.score == "reparam":
            # at u = μ_t + σ_t ε_t with the executed noise fixed, also under AR(1) noise (its residual is fixed too)
            eps = jax.lax.stop_gradient(self.policy.noise(rec.z, u))
            g_logp = self._score_gradient(s, rec, jax.grad(self.policy.reparam_log_prob)(rec.z, eps))
        elif s.previous is None:
            g_logp = self._score_gradient(s, rec, jax.grad(self.policy.log_prob)(rec.z, u))
        else:
            # log π(u_t | h_t, step t − 1) depends on z_{t−1} too: its gradient also flows through step t − 1's
            # traces (a tuned encoder's only through x_t: the truncation of `rtrrl.encoded`)
            p = s.previous
            rho = self.config.noise_correlation * p.valid
            dz_now, dz_prev = jax.grad(self.policy.correlated_log_prob, argnums=(0, 2))(rec.z, u, p.rec.z, p.u, rho)
            g_logp = _axpy(1.0, self._score_gradient(s, p.rec, dz_prev, through_input=False),
                           self._score_gradient(s, rec, dz_now))
        c = self.config
        if c.entropy == 0.0 and c.anchor == 0.0:
            return g_logp, None
        dz_direct = jnp.zeros_like(rec.z)
        if c.entropy > 0.0:
            dz_direct = dz_direct + c.entropy * jax.grad(self.policy.entropy)(rec.z)
        if c.anchor > 0.0:
            dz_direct = dz_direct - c.anchor * jax.grad(self.policy.kl)(rec.z, s.reference_rec.z)
        return g_logp, s.actor.grads(rec.state, rec.traces, rec.x, dz_direct, s.actor_feedback)

    @staticmethod
    def _score_gradient(s: AgentState, rec: Recurrent, dz_logp: jax.Array, through_input: bool = True):
        """∇θ_A of the score through `rec`'s traces, for ∂log π/∂z = `dz_logp` at `rec`."""
        return s.actor.grads(rec.state, rec.traces, rec.x, dz_logp, s.actor_feedback, through_input)

    def critic_gradient(self, s: AgentState):
        """∇θ_C v̂(h_C,t) through the critic's traces."""
        rec = s.critic_rec
        return s.critic.grads(rec.state, rec.traces, rec.x, jnp.ones(1, rec.z.dtype), s.critic_feedback)

    def penalty_gradient(self, actor: RecurrentNet, actor_pre: RecurrentNet):
        """∇θ of β‖θ − θ_pre‖²."""
        return jax.tree.map(lambda a, p: 2.0 * self.config.penalty * (a - p), actor, actor_pre)

    # -- the step: TD update → proposal, guard, continue or restart ---------------------------------
    def td_update(self, s: AgentState, x_next, reward, terminated) -> Proposal:
        """The TD(λ) update of the module docstring, at the current parameters, before the guard sees it."""
        c = self.config
        critic_next = self._advance(s.critic, s.critic_rec, x_next, False)
        v_now, v_next = s.critic_rec.z[0], critic_next.z[0]
        td = reward + c.gamma * (1.0 - terminated.astype(v_next.dtype)) * v_next - v_now
        # eligibility traces
        g_logp, g_direct = self.actor_gradients(s)
        e_actor = _axpy(c.gamma * c.lambda_actor, s.e_actor, g_logp)
        e_critic = _axpy(c.gamma * c.lambda_critic, s.e_critic, self.critic_gradient(s))
        # updates (ascent directions)
        d_critic = jax.tree.map(lambda e: td * e, e_critic)
        d_actor = jax.tree.map(lambda e: td * e, e_actor)
        if g_direct is not None:
            d_actor = _axpy(1.0, g_direct, d_actor)
        if c.penalty > 0.0:
            d_actor = _axpy(-1.0, self.penalty_gradient(s.actor, s.actor_pre), d_actor)
        rule_actor, rule_critic = self.optimizers
        step_actor, opt_actor = rule_actor.update(d_actor, s.opt_actor, s.actor)
        step_critic, opt_critic = rule_critic.update(d_critic, s.opt_critic, s.critic)
        actor, critic = optax.apply_updates(s.actor, step_actor), optax.apply_updates(s.critic, step_critic)
        lr_actor = jnp.asarray(c.actor_optimizer.schedule.optax()(s.step))
        learned = Learned(actor.project(), critic.project(), opt_actor, opt_critic, e_actor, e_critic)
        return Proposal(learned, td, v_now, lr_actor, critic_next)

    def continue_or_restart(self, s: AgentState, actor, critic, critic_next: Recurrent, x_next, x_start, restart,
                            batch_axis) -> tuple[Recurrent, Recurrent, Recurrent | None]:
        """Both networks' next time step: continue at x_next (at the pre-update parameters, like every forward
        pass; the critic's continuation is `critic_next`), or restart at x_start with the parameters the next
        update will use (`actor`, `critic`: after a restore, the good ones). The anchor's clone, if any, follows
        on the same input."""
        actor_rec = cond_or_select(
            restart, lambda: self._advance(actor, s.actor_rec, x_start, True),
            lambda: self._advance(s.actor, s.actor_rec, x_next, False), batch_axis,
        )
        critic_rec = cond_or_select(
            restart, lambda: self._advance(critic, s.critic_rec, x_start, True), lambda: critic_next, batch_axis
        )
        if s.reference_rec is None:
            return actor_rec, critic_rec, None
        reference_rec = cond_or_select(
            restart, lambda: self._advance_untraced(s.actor_pre, s.reference_rec, x_start, True),
            lambda: self._advance_untraced(s.actor_pre, s.reference_rec, x_next, False), batch_axis,
        )
        return actor_rec, critic_rec, reference_rec

    def step(self, s: AgentState, x_next, reward, terminated, truncated, x_start, batch_axis: str | None = None):
        """One RTRRL update for the transition into x_next; returns (state, next action, metrics).

        `batch_axis`: the vmap axis name when several agents step together (see `cond_or_select`).
        """
        done = jnp.logical_or(terminated, truncated)
        proposal = self.td_update(s, x_next, reward, terminated)
        td, new = proposal.td, proposal.learned

        # the guard: a non-finite update is skipped; non-finite states or traces also restart both networks
        states_ok = all_finite((s.actor_rec, proposal.critic_next))
        ok = jnp.logical_and(states_ok, all_finite((new.actor, new.critic, td)))
        current = Learned(s.actor, s.critic, s.opt_actor, s.opt_critic, s.e_actor, s.e_critic)
        kept, restore, guard = self.guard.apply(ok, new, current, s.guard)
        actor, critic = jax.tree.map(lambda g, p: jnp.where(restore, g, p), s.good, (kept.actor, kept.critic))

        restart = jnp.logical_or(jnp.logical_or(done, restore), ~states_ok)
        actor_rec, critic_rec, reference_rec = self.continue_or_restart(
            s, actor, critic, proposal.critic_next, x_next, x_start, restart, batch_axis)
        clear = lambda tree: jax.tree.map(lambda t: jnp.where(restart, jnp.zeros_like(t), t), tree)
        e_actor, e_critic = clear(kept.e_actor), clear(kept.e_critic)
        good = jax.tree.map(
            lambda new, old: jnp.where(jnp.logical_and(done, ok), new, old), (actor, critic), s.good
        )

        previous_rec = s.actor_rec
        s = s._replace(
            actor=actor, critic=critic, good=good, actor_rec=actor_rec, critic_rec=critic_rec,
            reference_rec=reference_rec, e_actor=e_actor, e_critic=e_critic, opt_actor=kept.opt_actor,
            opt_critic=kept.opt_critic,
            step=s.step + ok.astype(jnp.int32), guard=guard,
        )
        previous = (None if s.previous is None
                    else Previous(previous_rec, s.u, (~restart).astype(s.previous.valid.dtype)))
        u, key = self._sample(s, actor_rec, previous)
        s = s._replace(u=u, key=key, previous=previous)
        pairs = zip(jax.tree.leaves(actor), jax.tree.leaves(s.actor_pre), strict=True)
        distance = jnp.sqrt(sum(jnp.sum((a - p) ** 2) for a, p in pairs))
        metrics = jnp.concatenate([
            jnp.stack([td, proposal.v_now, self.policy.entropy(s.actor_rec.z), (~ok), restore, proposal.lr_actor,
                       done, distance]),
            (jnp.zeros(0, td.dtype) if reference_rec is None
             else jnp.stack([self.policy.kl(actor_rec.z, reference_rec.z)])),
            self.policy.diagnostics(s.actor_rec.z),
        ]).astype(td.dtype)
        return s, self._action(u), metrics

    def compile(self, example: AgentState, encode=None, vmapped: bool = False) -> CompiledAgent:
        return CompiledAgent.build(self, example, encode, vmapped)


@dataclass(frozen=True, eq=False)
class CompiledAgent:
    """The agent's per-step functions over flat buffers (`rtrrl.flat`)."""

    agent: Agent
    flat: Flattener
    begin: Any  # (Buffers, obs) -> (Buffers, action)
    step: Any  # (Buffers, obs_next, r, term, trunc, obs_start) -> (Buffers, action, metrics)
    action: Any = None  # Buffers -> the action of the state's current sample (a resumed run's first action)

    @classmethod
    def build(cls, agent: Agent, example: AgentState, encode=None, vmapped: bool = False) -> CompiledAgent:
        """`encode` (obs → x, e.g. a frozen CNN encoder) runs inside the jitted functions.

        With `vmapped`, both functions take a leading batch axis on every argument: several agents (e.g.
        seeds) advance in one call; `example` is then one agent's state.
        """
        flat = Flattener.of(example)
        encode = encode or (lambda obs: jnp.asarray(obs, jnp.float32))
        axis = "agents" if vmapped else None

        def begin(buffers, obs):
            s, a = agent.begin(flat.unpack(buffers), encode(obs))
            return flat.pack(s), a

        def step(buffers, obs_next, reward, terminated, truncated, obs_start):
            x_next = encode(obs_next)
            # the new episode's first observation is only encoded when there is one
            done = jnp.logical_or(terminated, truncated)
            x_start = cond_or_select(done, lambda: encode(obs_start), lambda: x_next, axis)
            s, a, m = agent.step(flat.unpack(buffers), x_next, reward, terminated, truncated, x_start, axis)
            return flat.pack(s), a, m

        def action(buffers):
            return agent._action(flat.unpack(buffers).u)

        if vmapped:
            begin, step, action = jax.vmap(begin), jax.vmap(step, axis_name=axis), jax.vmap(action)
        # not donated: an output aliased to the input makes XLA copy the whole input buffer first (the parts
        # that do not change, e.g. θ_pre, are read from it while the output is written)
        return cls(agent, flat, jax.jit(begin), jax.jit(step), jax.jit(action))

    def pack(self, s: AgentState) -> Buffers:
        return self.flat.pack(s)

    def unpack(self, buffers: Buffers) -> AgentState:
        return self.flat.unpack(buffers)


def as_numpy_metrics(metrics, names: tuple[str, ...] = STEP_METRICS) -> dict[str, np.ndarray]:
    """Per-step metrics (…, len(names)) as named arrays (`names`: the agent's `metric_names`)."""
    m = np.asarray(metrics)
    return {name: m[..., i] for i, name in enumerate(names)}
