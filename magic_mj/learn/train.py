"""Training: the typed config and the pure jit-able update (rollout + loss + optimiser).

    fns = make_train(config, env, policy)
    state = jax.jit(fns.init)(jax.random.key(config.seed))
    state, metrics = jax.jit(fns.update)(state)             # one update
    state, metrics = jax.jit(jax.vmap(fns.train))(keys)     # whole runs, many seeds at once

    summary = run_training(config, env, policy, "runs/x")    # logs, checkpoints, resume

The host side (`run_training`: checkpoints, resume, callbacks) lives in `magic_mj.learn.driver`
and the run directory's logs and plots in `magic_mj.learn.logger`; both are re-exported here.

One update = refresh the reset pool, roll out `rollout_len` steps of `num_envs` envs (with
cut="episodes": fresh episodes in every env, each run whole until the env has >= rollout_len steps,
the reference's batching), then one REINFORCE step (the thesis's algorithm) or PPO epochs over the
batch. Everything inside is pure JAX, so the driver jit-compiles `updates_per_chunk` updates as a
single `lax.scan`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from magic_mj import config as config_lib
from magic_mj.learn.ppo import PPOConfig, ppo_update
from magic_mj.learn.reinforce import reinforce_update
from magic_mj.learn.rollout import (
    LinkMaskFn,
    RolloutState,
    Trajectory,
    episodes_scan_len,
    init_rollout_state,
    refresh_reset_pool,
    rollout,
    start_episodes,
)
from magic_mj.policies.base import Policy
from magic_mj.tasks.base import Env

Learner = Literal["reinforce", "ppo"]
LEARNERS: tuple[str, ...] = ("reinforce", "ppo")
TRUNCATIONS: tuple[str, ...] = ("auto", "terminal", "bootstrap", "drop")
CUTS: tuple[str, ...] = ("bootstrap", "mask", "episodes")
LOSS_ALIVE: tuple[str, ...] = ("auto", "after", "before")
OPTIMIZERS: tuple[str, ...] = ("auto", "rmsprop", "adam")

RESUMABLE_FIELDS: tuple[str, ...] = (
    "config.total_steps",
    "config.updates_per_chunk",
    "config.checkpoint_every",
    "config.keep_checkpoints",
    "config.log_every",
    "config.num_devices",
)
"""Config fields a resumed run may change: they don't alter what one update computes.
(A different updates_per_chunk changes compiled chunk boundaries, so bit-identity is then only
up to XLA's float reassociation.)"""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run. Defaults are the thesis's REINFORCE setup
    (`TrainConfig.for_learner("ppo")` gives PPO defaults)."""

    learner: Learner = "reinforce"
    num_envs: int = 16
    """Envs stepped in parallel (the reference runs 16 processes)."""
    rollout_len: int = 500
    """Steps per env per update; episodes continue across updates, except with cut="episodes":
    whole episodes until the env has >= rollout_len steps (the reference: >= 500 per process)."""
    total_steps: int = 1_000_000
    """Env steps to train for, rounded up to whole updates of num_envs * rollout_len steps (with
    cut="episodes" an update holds at least that many; the logs count the real steps)."""
    seed: int = 0
    lr: float = 1e-3
    lr_schedule: Literal["constant", "linear"] = "constant"
    """"linear": the learning rate falls linearly from lr to lr * lr_end over the run's
    optimiser steps (num_updates x epochs x minibatches for PPO), as Brax/CleanRL anneal it."""
    lr_end: float = 0.0
    """Final learning rate of the linear schedule, as a fraction of lr."""
    gamma: float = 1.0
    value_coeff: float = 0.01
    entropy_coef: float = 0.0
    detach_gap: int = 10
    """Cut back-propagation through the LSTM carry every this many episode steps."""
    mean_ratio: float = 0.0
    """REINFORCE returns: weight of the team-mean return against the agent's own (0: MAGIC's)."""
    cut: Literal["bootstrap", "mask", "episodes"] = "bootstrap"
    """Episodes cut by the batch end: bootstrap from V at the cut, or leave their tail out of the
    loss ("mask"); "episodes": never cut (every update starts fresh episodes and runs each to its
    end: Monte-Carlo returns, BPTT's detach grid aligned to episode starts, as the reference)."""
    loss_alive: Literal["auto", "after", "before"] = "auto"
    """Alive mask weighting REINFORCE's loss: "after" the step (the reference's `info['alive_mask']`)
    or "before" it (what the policy saw); "auto" = after for reinforce, before for ppo."""
    truncation: Literal["auto", "terminal", "bootstrap", "drop"] = "auto"
    """Time-outs: "terminal" (the reference), "bootstrap" from V of the final state, "drop" the
    step (PPO only); "auto" = terminal for reinforce, bootstrap for ppo."""
    optimizer: Literal["auto", "rmsprop", "adam"] = "auto"
    """"auto" = RMSprop for reinforce (the reference's), Adam for ppo."""
    rmsprop_decay: float = 0.97
    rmsprop_eps: float = 1e-6
    """Added outside the square root, as PyTorch's RMSprop."""
    adam_eps: float = 1e-5
    max_grad_norm: float | None = None
    """Clip gradients to this global norm; None: no clipping (the reference)."""
    action_bound: Literal["tanh", "clip"] = "tanh"
    """How continuous actions respect their bounds (`magic_mj.policies.heads`)."""
    message_noise: float = 0.0
    """Std of Gaussian noise on every message during training (passed to policy.apply)."""
    reset_pool_size: int = 0
    """Pre-computed reset states per update; 0 means num_envs (cut="episodes": num_envs *
    ceil(rollout_len / 10), enough restarts for episodes of 10 steps on average)."""
    ppo: PPOConfig = PPOConfig()
    teacher_coef: float = 0.0
    """PPO only: weight of the kickstarting term, the cross-entropy of the task's scripted heuristic
    (`env.scripted_action`) at the states the policy visits (`magic_mj.learn.ppo`); 0: off."""
    teacher_steps: int = 0
    """Env steps over which teacher_coef decays linearly to 0 (0: it stays constant)."""
    updates_per_chunk: int = 10
    """Updates compiled into one lax.scan by `run_training`."""
    log_every: int = 1
    """Write a CSV/TensorBoard row every this many updates."""
    checkpoint_every: int = 100
    """Updates between checkpoints (one is also written at the end)."""
    keep_checkpoints: int = 3
    num_devices: int = 0
    """Devices to shard the env batch over (0: all devices, over every host after
    jax.distributed.initialize); num_envs must divide evenly."""

    def __post_init__(self):
        config_lib.check_fields(self)

        def need(ok, what):
            if not ok:
                raise ValueError(f"TrainConfig: {what}")

        need(self.learner in LEARNERS, f"learner must be one of {LEARNERS}, got {self.learner!r}")
        need(
            self.truncation in TRUNCATIONS,
            f"truncation must be one of {TRUNCATIONS}, got {self.truncation!r}",
        )
        need(self.cut in CUTS, f"cut must be one of {CUTS}, got {self.cut!r}")
        need(
            self.loss_alive in LOSS_ALIVE, f"loss_alive must be one of {LOSS_ALIVE}, got {self.loss_alive!r}"
        )
        need(
            not (self.learner == "ppo" and self.loss_alive == "after"),
            "loss_alive='after' is for reinforce; ppo weights its loss with the alive mask the policy saw",
        )
        need(self.optimizer in OPTIMIZERS, f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        need(
            self.action_bound in ("tanh", "clip"),
            f"action_bound must be 'tanh' or 'clip', got {self.action_bound!r}",
        )
        need(isinstance(self.ppo, PPOConfig), f"ppo must be a PPOConfig, got {type(self.ppo).__name__}")
        for name in ("num_envs", "rollout_len", "total_steps", "detach_gap", "updates_per_chunk", "log_every",
                     "checkpoint_every", "keep_checkpoints"):  # fmt: skip
            need(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
        need(self.reset_pool_size >= 0, f"reset_pool_size must be >= 0, got {self.reset_pool_size}")
        need(self.lr > 0, f"lr must be > 0, got {self.lr}")
        need(
            self.lr_schedule in ("constant", "linear"),
            f"lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}",
        )
        need(0 <= self.lr_end <= 1, f"lr_end is a fraction of lr in [0, 1], got {self.lr_end}")
        need(0 < self.gamma <= 1, f"gamma must be in (0, 1], got {self.gamma}")
        need(0 <= self.mean_ratio <= 1, f"mean_ratio must be in [0, 1], got {self.mean_ratio}")
        need(self.max_grad_norm is None or self.max_grad_norm > 0, "max_grad_norm must be > 0 or None")
        need(
            self.teacher_coef >= 0 and self.teacher_steps >= 0, "teacher_coef and teacher_steps must be >= 0"
        )
        need(
            self.teacher_coef == 0 or self.learner == "ppo",
            "teacher_coef (kickstarting from the scripted heuristic) is implemented for learner='ppo' only",
        )
        need(
            not (self.learner == "reinforce" and self.truncation == "drop"),
            "truncation='drop' is for ppo; reinforce's returns use 'terminal' or 'bootstrap'",
        )
        if self.learner == "ppo":
            need(
                self.num_envs % self.ppo.num_minibatches == 0,
                f"num_envs {self.num_envs} must be divisible by ppo.num_minibatches {self.ppo.num_minibatches}",
            )

    @classmethod
    def for_learner(cls, learner: Learner, **overrides) -> TrainConfig:
        """Config with the usual defaults of `learner` (PPO: Adam 3e-4, gamma 0.99, value_coeff 0.5,
        entropy 0.01, grad-norm clip 0.5); keyword overrides win."""
        base: dict[str, Any] = {"learner": learner}
        if learner == "ppo":
            base.update(lr=3e-4, gamma=0.99, value_coeff=0.5, entropy_coef=0.01, max_grad_norm=0.5)
        return cls(**{**base, **overrides})

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_len

    @property
    def num_updates(self) -> int:
        return math.ceil(self.total_steps / self.steps_per_update)

    @property
    def resolved_truncation(self) -> str:
        if self.truncation != "auto":
            return self.truncation
        return "terminal" if self.learner == "reinforce" else "bootstrap"

    @property
    def pool_size(self) -> int:
        """Reset states drawn per update (`reset_pool_size` resolved)."""
        if self.reset_pool_size:
            return self.reset_pool_size
        return self.num_envs * (math.ceil(self.rollout_len / 10) if self.cut == "episodes" else 1)

    @property
    def resolved_loss_alive(self) -> str:
        if self.loss_alive != "auto":
            return self.loss_alive
        return "after" if self.learner == "reinforce" else "before"

    @property
    def resolved_optimizer(self) -> str:
        if self.optimizer != "auto":
            return self.optimizer
        return "rmsprop" if self.learner == "reinforce" else "adam"


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    return dataclasses.asdict(config)


def config_from_dict(d: Mapping[str, Any]) -> TrainConfig:
    """Inverse of config_to_dict (JSON-loaded dicts included); unknown fields raise ValueError."""
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = set(d) - fields
    if unknown:
        raise ValueError(f"unknown TrainConfig fields {sorted(unknown)}")
    d = dict(d)
    if isinstance(d.get("ppo"), Mapping):
        ppo_fields = {f.name for f in dataclasses.fields(PPOConfig)}
        bad = set(d["ppo"]) - ppo_fields
        if bad:
            raise ValueError(f"unknown PPOConfig fields {sorted(bad)}")
        d["ppo"] = PPOConfig(**d["ppo"])
    return TrainConfig(**d)


def make_optimizer(config: TrainConfig, lr_scale_slot: bool = False) -> optax.GradientTransformation:
    """RMSprop as PyTorch's (decay 0.97, eps outside the sqrt) or Adam, after optional clipping;
    the learning rate constant or linearly annealed (`lr_schedule`). With `lr_scale_slot` the
    updates are then multiplied by a factor held in the optimiser state (1 at init; set it with
    `set_lr_scale`), so runs with different learning rates vmap as one program."""
    lr: float | optax.Schedule = config.lr
    if config.lr_schedule == "linear":
        per_update = config.ppo.epochs * config.ppo.num_minibatches if config.learner == "ppo" else 1
        lr = optax.linear_schedule(config.lr, config.lr * config.lr_end, config.num_updates * per_update)
    if config.resolved_optimizer == "rmsprop":
        tx = optax.rmsprop(lr, decay=config.rmsprop_decay, eps=config.rmsprop_eps, eps_in_sqrt=False)
    else:
        tx = optax.adam(lr, eps=config.adam_eps)
    if config.max_grad_norm is not None:
        tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), tx)
    if lr_scale_slot:
        tx = optax.chain(tx, optax.inject_hyperparams(optax.scale)(step_size=1.0))
    return tx


def set_lr_scale(opt_state: Any, scale: jax.Array | float) -> Any:
    """`opt_state` of `make_optimizer(..., lr_scale_slot=True)` with its learning-rate factor set."""
    *rest, slot = opt_state
    if not isinstance(slot, optax.InjectStatefulHyperparamsState) or "step_size" not in slot.hyperparams:
        raise ValueError("set_lr_scale needs the state of make_optimizer(config, lr_scale_slot=True)")
    hyper = {**slot.hyperparams, "step_size": jnp.asarray(scale, jnp.float32)}
    return (*rest, slot._replace(hyperparams=hyper))


@struct.dataclass
class TrainState:
    """The whole state of a run; a pytree, so it checkpoints and vmaps over seeds."""

    params: Any
    opt_state: Any
    rollout: RolloutState
    key: jax.Array
    update: jax.Array
    """[] int32 updates done."""


class TrainFns(NamedTuple):
    init: Callable[[jax.Array], TrainState]
    """key -> fresh state."""
    update: Callable[[TrainState], tuple[TrainState, dict[str, jax.Array]]]
    """One update; metrics are scalars except density [n_rounds]."""
    train: Callable[[jax.Array], tuple[TrainState, dict[str, jax.Array]]]
    """key -> (final state, metrics stacked over config.num_updates): a whole run, PureJaxRL style."""


def episode_stats(traj: Trajectory, metric_names: Sequence[str]) -> dict[str, jax.Array]:
    """Means over the episodes that ended in this batch (NaN when none did), communication stats,
    and `batch_env_steps`, the env steps the batch holds."""
    done = traj.done
    n_ep = done.sum()
    out = {"episodes": n_ep.astype(jnp.float32)}
    for name in metric_names:
        total = traj.metrics[name].sum()
        out[name] = jnp.where(n_ep > 0, total / jnp.maximum(n_ep, 1), jnp.nan)
    alive = traj.alive.astype(jnp.float32)
    n_alive = jnp.maximum(alive.sum(), 1.0)
    out["gate"] = (alive * traj.comm_action).sum() / n_alive
    # Only env-steps with two or more alive agents can have edges at all.
    can_talk = (traj.alive.sum(-1) >= 2).astype(jnp.float32)[..., None]
    out["density"] = (can_talk * traj.density).sum((0, 1)) / jnp.maximum(can_talk.sum((0, 1)), 1.0)
    out["agent_steps"] = alive.sum()
    steps = done.size if traj.step_valid is None else traj.step_valid.sum()
    out["batch_env_steps"] = jnp.asarray(steps, jnp.float32)
    return out


def _make_learner(config: TrainConfig, env: Env, policy: Policy, optimizer: optax.GradientTransformation):
    """`learn(params, opt_state, traj, key, update_index) -> (params, opt_state, metrics)`: the
    config's learner (REINFORCE, or PPO with the kickstarting teacher's weight at this update)."""
    common = dict(
        policy=policy,
        spec=env.action_spec,
        optimizer=optimizer,
        gamma=config.gamma,
        value_coeff=config.value_coeff,
        entropy_coef=config.entropy_coef,
        detach_gap=config.detach_gap,
        truncation=config.resolved_truncation,
        cut=config.cut,
        message_noise=config.message_noise,
        bound=config.action_bound,
    )

    def teacher_coef(update_index):
        if not config.teacher_steps:
            return jnp.asarray(config.teacher_coef, jnp.float32)
        done = update_index.astype(jnp.float32) * config.steps_per_update
        return config.teacher_coef * jnp.maximum(0.0, 1.0 - done / config.teacher_steps)

    if config.learner == "reinforce":

        def learn(params, opt_state, traj, key, update_index):
            return reinforce_update(
                params, opt_state, traj, key, mean_ratio=config.mean_ratio,
                loss_alive=config.resolved_loss_alive, **common,
            )  # fmt: skip

        return learn

    def learn(params, opt_state, traj, key, update_index):
        return ppo_update(
            params, opt_state, traj, key, config=config.ppo, teacher_coef=teacher_coef(update_index), **common
        )

    return learn


def make_train(
    config: TrainConfig,
    env: Env,
    policy: Policy,
    *,
    link_mask_fn: LinkMaskFn | None = None,
    lr_scale_slot: bool = False,
) -> TrainFns:
    """Pure init / update / train functions for this config (jit or vmap them as you like);
    `lr_scale_slot`: see `make_optimizer`."""
    optimizer = make_optimizer(config, lr_scale_slot)
    truncation = config.resolved_truncation
    learn = _make_learner(config, env, policy, optimizer)
    teacher = None
    if config.teacher_coef > 0:
        if not env.has_scripted_action:
            raise ValueError(f"teacher_coef > 0 needs a task with a scripted heuristic; {env.name} has none")
        teacher = jax.vmap(env.scripted_action)

    def init(key: jax.Array) -> TrainState:
        k_params, k_env, key = jax.random.split(key, 3)
        params = policy.init(k_params, env.n_agents)
        return TrainState(
            params=params,
            opt_state=optimizer.init(params),
            rollout=init_rollout_state(env, policy, k_env, config.num_envs, config.pool_size),
            key=key,
            update=jnp.zeros((), jnp.int32),
        )

    episodes = config.cut == "episodes"
    scan_len = episodes_scan_len(config.rollout_len, env.max_steps) if episodes else config.rollout_len

    def update(state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        key, k_pool, k_roll, k_learn = jax.random.split(state.key, 4)
        rs = refresh_reset_pool(env, state.rollout, k_pool)
        if episodes:
            rs = start_episodes(env, policy, rs, jax.random.fold_in(k_pool, 1))
        rs, traj = rollout(
            env, policy, state.params, rs, k_roll, scan_len,
            link_mask_fn=link_mask_fn, message_noise=config.message_noise,
            bootstrap_truncation=truncation == "bootstrap", bound=config.action_bound,
            min_steps=config.rollout_len if episodes else None, teacher=teacher,
        )  # fmt: skip
        params, opt_state, learn_metrics = learn(state.params, state.opt_state, traj, k_learn, state.update)
        metrics = {**episode_stats(traj, env.metric_names), **learn_metrics}
        new = TrainState(params=params, opt_state=opt_state, rollout=rs, key=key, update=state.update + 1)
        return new, metrics

    def train(key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        state = init(key)
        return jax.lax.scan(lambda s, _: update(s), state, None, length=config.num_updates)

    return TrainFns(init=init, update=update, train=train)


_REEXPORTS = {
    "run_training": "driver", "place_on_devices": "driver", "run_meta": "driver", "describe": "driver",
    "Callback": "driver", "RunLogger": "logger",
}  # fmt: skip


def __getattr__(name: str) -> Any:
    """The driver's and logger's public names, importable from here as before the split (lazily:
    both import this module)."""
    if name in _REEXPORTS:
        import importlib

        return getattr(importlib.import_module(f"magic_mj.learn.{_REEXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
