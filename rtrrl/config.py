"""Typed experiment configuration: params.yaml (the paper profile) + an optional override profile.

`load_params(path, profile=None)` parses YAML into frozen dataclasses and stops at the first problem with
one message naming the key and the file: an unknown or missing key, a wrong type, a value out of range, or a
name that does not exist (a cell type, an action dimension of `pretrain.censor`).
The base file names every section and key (the dataclass defaults serve code that builds configs directly);
a profile overrides some of them.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import yaml

from rtrrl.agent import AgentConfig
from rtrrl.cells import CELLS
from rtrrl.optim import Optimizer, Schedule
from rtrrl.policy import TanhGaussian
from rtrrl.tasks import TASKS, check_censored


class ConfigError(ValueError):
    """A configuration value that is unknown, mistyped or out of range (the message names key and file)."""


def _range(ge=None, gt=None, le=None):
    return {"ge": ge, "gt": gt, "le": le}


def num(default, **bounds):
    return field(default=default, metadata=_range(**bounds))


@dataclass(frozen=True)
class DemosConfig:
    episodes: int = num(3, ge=1)
    frames: int = num(1000, ge=16)
    driver_seed: int = 0


@dataclass(frozen=True)
class ModelConfig:
    hidden: int = num(64, ge=1)
    latent: int = num(32, ge=1)
    ctrnn_rule: Literal["rflo", "rtrl"] = "rflo"


@dataclass(frozen=True)
class PretrainConfig:
    epochs: int = num(20, ge=1)
    lr: float = num(1e-3, gt=0)
    seq_len: int = num(32, ge=1)
    batch_size: int = num(2, ge=1)
    rec_weight: float = num(1.0, ge=0)
    val_fraction: float = num(0.1, ge=0, le=0.9)
    shift: int = num(4, ge=0)  # augmentation: ± pixels per window (frames only)
    carry_state: bool = True  # windows start from the state the actor reaches along its recording, not from zero
    keep_best: bool = True  # keep the best scored epoch (by `select_by`) instead of the last
    # the mode's return on the selection tracks / layout, or the validation loss
    select_by: Literal["driving", "val_loss"] = "driving"
    # action dimensions whose rest at the lower bound is fitted as u ≤ atanh(low/m)
    censor: list[str] = field(default_factory=lambda: ["brake"])
    select_from: int = num(4, ge=1)
    select_every: int = num(2, ge=1)


@dataclass(frozen=True)
class EnvConfig:
    penalty_k: float = num(0.1, ge=0)
    # the learners' p_t (rtrrl.envs.carracing.PENALTY_MODES; evaluations: hull), counted twice as the authors' code
    # does (k_eff ≈ 2k; evaluations: once)
    penalty_mode: Literal["hull", "wheels", "log"] = "hull"
    penalty_double_count: bool = False
    lap_steps: int = num(1000, ge=1)
    eval_tracks: list[int] = field(default_factory=lambda: [10001, 10002, 10003])
    finetune_track: int = 20000  # the track of every fine-tuning lap
    track_per_seed: bool = False  # seed s fine-tunes on track finetune_track + TRACK_STRIDE·s (else every seed on one)
    renderer: Literal["fast", "stock"] = "fast"  # rtrrl's byte-identical, faster CarRacing, or gymnasium's
    # learners get potential-based shaping of the tile reward (rtrrl.envs.carracing.PotentialShaping)
    tile_shaping: bool = False
    # fine-tuning (RTRRL, PPO) evaluates the mode on eval_tracks after every lap (the paper's line plot)
    eval_every_lap: bool = True


#: The library's RTRRL defaults (the paper's fine-tuning table), the defaults of `finetune`.
_RTRRL = AgentConfig()
_ACTOR_LR = _RTRRL.actor_optimizer.schedule


@dataclass(frozen=True)
class FinetuneConfig:
    laps: int = num(10, ge=1)
    gamma: float = num(_RTRRL.gamma, ge=0, le=1)
    lam: float = num(_RTRRL.lambda_actor, ge=0, le=1)  # λ of both networks' eligibility traces
    actor_lr: float = num(_ACTOR_LR.lr, ge=0)
    critic_lr: float = num(_RTRRL.critic_optimizer.schedule.lr, ge=0)
    warmup_steps: int = num(_ACTOR_LR.warmup_steps, ge=0)
    delay_steps: int = num(_ACTOR_LR.delay_steps, ge=0)  # actor lr 0 for the first N steps: the critic learns first
    decay: Literal["constant", "linear", "cosine", "exponential"] = _ACTOR_LR.decay
    decay_steps: int = num(_ACTOR_LR.decay_steps, ge=1)
    entropy: float = num(_RTRRL.entropy, ge=0)
    anchor: float = num(_RTRRL.anchor, ge=0)  # β_π: RTRRL's actor is pulled toward the clone's action distribution (KL)
    penalty: float = num(_RTRRL.penalty, ge=0)
    # both networks: Adam's normalisation of the ascent direction, else plain SGD
    adam: bool = _RTRRL.actor_optimizer.adam
    # σ cap of the behaviour policy; null: the model's
    sigma_max: float | None = num(_RTRRL.sigma_max, gt=TanhGaussian.sigma_min)
    # ρ of RTRRL's AR(1) exploration noise; 0: white
    noise_correlation: float = num(_RTRRL.noise_correlation, ge=0, le=0.999)
    # RTRRL's actor gradient of log π (rtrrl.agent.SCORES): the score of the sample taken, or the authors'
    # (at the reparameterised sample); and whether it fine-tunes the CNN encoder too (rtrrl.encoded)
    score: Literal["textbook", "reparam"] = _RTRRL.score
    encoder: Literal["frozen", "tuned"] = "frozen"

    def agent_config(self) -> AgentConfig:
        """The agent's settings: one optimiser spec per network (the actor's rate on its schedule)."""
        actor_lr = Schedule(self.actor_lr, self.warmup_steps, self.decay, self.decay_steps,
                            delay_steps=self.delay_steps)
        return AgentConfig(
            gamma=self.gamma, lambda_actor=self.lam, lambda_critic=self.lam,
            actor_optimizer=Optimizer(actor_lr, self.adam),
            critic_optimizer=Optimizer(Schedule(self.critic_lr), self.adam),
            entropy=self.entropy, anchor=self.anchor, penalty=self.penalty, sigma_max=self.sigma_max,
            noise_correlation=self.noise_correlation, score=self.score,
        )


@dataclass(frozen=True)
class PPOParams:
    """The PPO baseline's own settings; γ, λ (GAE), learning rates, entropy and penalty are `finetune`'s."""

    clip: float = num(0.2, gt=0)
    epochs: int = num(4, ge=1)
    chunk: int = num(32, ge=1)  # truncated-BPTT length
    minibatch: int = num(8, ge=1)  # chunks per gradient step
    max_grad_norm: float = num(0.5, gt=0)


@dataclass(frozen=True)
class ShiftConfig:
    delta: float = num(0.2, ge=-2, le=2)
    after_steps: int = num(10_000, ge=0)
    laps: int = num(20, ge=1)


DriverStyle = Literal["cautious", "late", "steady", "wobbly"]
Layout = Literal["bean", "oval", "squircle"]


@dataclass(frozen=True)
class LineTrackingParams:
    """The LineTracking experiment; model, pretraining and RTRRL settings are shared with CarRacing, but for the
    optimiser (`adam`, in finetune.adam's place)."""

    cells: list[str] = field(default_factory=lambda: ["ctrnn", "lru", "lrcssm"])  # cloned and evaluated
    # fine-tuned (the paper fine-tunes no LRU here: its LRU clones failed), and given the two shifts (the paper's
    # shift table is the CT-RNN's); each a subset of `cells`, whose clones they start from
    finetune_cells: list[str] = field(default_factory=lambda: ["ctrnn", "lrcssm"])
    shift_cells: list[str] = field(default_factory=lambda: ["ctrnn"])
    sessions: int = num(4, ge=1)  # demonstration sessions (MMDVS-LF session folders)
    frames: int = num(3000, ge=16)  # frames per session (100 Hz)
    styles: list[DriverStyle] = field(default_factory=lambda: ["cautious", "late", "steady", "wobbly"])
    demo_layouts: list[Layout] = field(default_factory=lambda: ["bean", "oval", "squircle"])
    layout: Layout = "oval"  # evaluation and fine-tuning line
    d_max: float = num(0.35, gt=0)  # m, operator intervention distance
    max_lap_steps: int = num(4000, ge=1)
    eval_laps: int = num(3, ge=1)
    laps: int = num(10, ge=1)
    event_frame_every: int = num(10, ge=0)  # MCAP: log every N-th event frame
    shift_rad: float = num(0.1, ge=-0.26, le=0.26)  # steering offset δ_s
    shift_after_steps: int = num(3_500, ge=0)  # N_s: in the third lap, as the paper's 100 s were on its line
    shift_laps: int = num(10, ge=1)
    # RTRRL's optimiser here (finetune.adam's place; finetune's rates): plain SGD at the paper's rates overflows
    # every LrcSSM critic within 400 steps on this reward's scale (docs/notebook.md)
    adam: bool = True


@dataclass(frozen=True)
class Params:
    cells: list[str] = field(default_factory=lambda: ["ctrnn", "lru", "lrcssm"])
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])
    demos: DemosConfig = field(default_factory=DemosConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    ppo: PPOParams = field(default_factory=PPOParams)
    shift: ShiftConfig = field(default_factory=ShiftConfig)
    linetracking: LineTrackingParams = field(default_factory=LineTrackingParams)

    def __post_init__(self):
        for key, cells in (("cells", self.cells), ("linetracking.cells", self.linetracking.cells)):
            unknown = [c for c in cells if c not in CELLS]
            if unknown:
                raise ConfigError(f"{key}: unknown cell type(s) {unknown}; choose from {sorted(CELLS)}")
        for key in ("finetune_cells", "shift_cells"):
            extra = [c for c in getattr(self.linetracking, key) if c not in self.linetracking.cells]
            if extra:
                raise ConfigError(f"linetracking.{key}: {extra} not in linetracking.cells "
                                  f"{self.linetracking.cells} (their clones are what it starts from)")
        try:  # both tasks pretrain with these settings
            check_censored(self.pretrain.censor)
        except ValueError as err:
            raise ConfigError(f"pretrain.censor: {err} (it applies to every task: {', '.join(TASKS)})") from None


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value, tp, where: str):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(value, inner, where)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {list(args)}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        return [_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value)]
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where)
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp is float and isinstance(value, str):  # YAML 1.1 reads 1e-6 (no dot) as a string
        try:
            return float(value)
        except ValueError:
            pass
    if tp is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if tp in (bool, str) and isinstance(value, tp):
        return value
    raise ConfigError(f"{where}: expected {_type_name(tp)}, got {type(value).__name__} {value!r}")


def _build(cls, data, where: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(fields)})")
    for name in fields:
        if name not in data:
            kind = "section" if dataclasses.is_dataclass(hints[name]) else "key"
            raise ConfigError(f"{where}.{name}: missing {kind} (no defaults: the file must write it down)")
    values = {}
    for name, value in data.items():
        key = f"{where}.{name}"
        v = _convert(value, hints[name], key)
        bounds = fields[name].metadata
        if v is not None and bounds:
            if bounds.get("ge") is not None and not v >= bounds["ge"]:
                raise ConfigError(f"{key}: {v} is below the minimum {bounds['ge']}")
            if bounds.get("gt") is not None and not v > bounds["gt"]:
                raise ConfigError(f"{key}: {v} must be greater than {bounds['gt']}")
            if bounds.get("le") is not None and not v <= bounds["le"]:
                raise ConfigError(f"{key}: {v} is above the maximum {bounds['le']}")
        values[name] = v
    return cls(**values)


def merge(base: dict, override: dict) -> dict:
    """Recursive dict merge: override's leaves replace base's."""
    out = dict(base)
    for k, v in override.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_yaml(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({err})") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def parse_params(data: dict, source: str) -> Params:
    try:
        return _build(Params, data, "")
    except ConfigError as err:
        message = str(err).lstrip(".")
        raise ConfigError(f"{source}: {message}") from None


def load_params(path: Path, profile: Path | None = None) -> Params:
    """Parse `path`, with `profile`'s overrides merged on top; errors name the key and the file."""
    data = read_yaml(path)
    params = parse_params(data, str(path))
    if profile is None:
        return params
    return parse_params(merge(data, read_yaml(profile)), str(profile))


def params_to_dict(params: Params) -> dict:
    return dataclasses.asdict(params)


def get_key(params: Params, dotted: str):
    """The value of the dotted key ("finetune.actor_lr") in `params`."""
    value = params
    for part in dotted.split("."):
        value = getattr(value, part)
    return value


def flatten(data: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} → {"a.b": 1} (for MLflow params)."""
    out = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        out |= flatten(v, key + ".") if isinstance(v, dict) else {key: v}
    return out
