"""Training: typed config, a pure jit-able update (rollout + loss + optimiser), and the host driver.

    fns = make_train(config, env, policy)
    state = jax.jit(fns.init)(jax.random.key(config.seed))
    state, metrics = jax.jit(fns.update)(state)             # one update
    state, metrics = jax.jit(jax.vmap(fns.train))(keys)     # whole runs, many seeds at once

    summary = run_training(config, env, policy, "runs/x")    # logs, checkpoints, resume

One update = refresh the reset pool, roll out `rollout_len` steps of `num_envs` envs (with
cut="episodes": fresh episodes in every env, each run whole until the env has >= rollout_len steps,
the reference's batching), then one REINFORCE step (the thesis's algorithm) or PPO epochs over the
batch. Everything inside is pure
JAX, so the driver jit-compiles `updates_per_chunk` updates as a single `lax.scan`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import pathlib
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from magic_mj.learn import checkpoint as ckpt_lib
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
        need(0 < self.gamma <= 1, f"gamma must be in (0, 1], got {self.gamma}")
        need(0 <= self.mean_ratio <= 1, f"mean_ratio must be in [0, 1], got {self.mean_ratio}")
        need(self.max_grad_norm is None or self.max_grad_norm > 0, "max_grad_norm must be > 0 or None")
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


def make_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    """RMSprop as PyTorch's (decay 0.97, eps outside the sqrt) or Adam, after optional clipping."""
    if config.resolved_optimizer == "rmsprop":
        tx = optax.rmsprop(config.lr, decay=config.rmsprop_decay, eps=config.rmsprop_eps, eps_in_sqrt=False)
    else:
        tx = optax.adam(config.lr, eps=config.adam_eps)
    if config.max_grad_norm is not None:
        tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), tx)
    return tx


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


def make_train(
    config: TrainConfig,
    env: Env,
    policy: Policy,
    *,
    link_mask_fn: LinkMaskFn | None = None,
) -> TrainFns:
    """Pure init / update / train functions for this config (jit or vmap them as you like)."""
    optimizer = make_optimizer(config)
    spec = env.action_spec
    truncation = config.resolved_truncation
    common = dict(
        policy=policy,
        spec=spec,
        optimizer=optimizer,
        gamma=config.gamma,
        value_coeff=config.value_coeff,
        entropy_coef=config.entropy_coef,
        detach_gap=config.detach_gap,
        truncation=truncation,
        cut=config.cut,
        message_noise=config.message_noise,
        bound=config.action_bound,
    )
    if config.learner == "reinforce":

        def learn(params, opt_state, traj, key):
            return reinforce_update(
                params, opt_state, traj, key, mean_ratio=config.mean_ratio,
                loss_alive=config.resolved_loss_alive, **common,
            )  # fmt: skip
    else:

        def learn(params, opt_state, traj, key):
            return ppo_update(params, opt_state, traj, key, config=config.ppo, **common)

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
            min_steps=config.rollout_len if episodes else None,
        )  # fmt: skip
        params, opt_state, learn_metrics = learn(state.params, state.opt_state, traj, k_learn)
        metrics = {**episode_stats(traj, env.metric_names), **learn_metrics}
        new = TrainState(params=params, opt_state=opt_state, rollout=rs, key=key, update=state.update + 1)
        return new, metrics

    def train(key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        state = init(key)
        return jax.lax.scan(lambda s, _: update(s), state, None, length=config.num_updates)

    return TrainFns(init=init, update=update, train=train)


# ---------------------------------------------------------------------------------------------
# Host-side driver


def _jsonable_fields(obj: Any) -> dict[str, Any]:
    """Public JSON-able attributes of an env or policy (dataclass fields or instance vars)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        items = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    else:
        items = {k: v for k, v in vars(obj).items() if not k.startswith("_")}
    out = {}
    for k, v in items.items():
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = dataclasses.asdict(v)
        try:
            ckpt_lib.dumps(v)
        except TypeError:
            continue  # models, arrays, callables: not part of the description
        out[k] = ckpt_lib.json_ready(v)
    return out


def describe(obj: Any) -> dict[str, Any]:
    """{"name", "class" (module.qualname), "fields"} of an env or policy, stored in checkpoints so
    evaluation can rebuild it and resume can check it is the same."""
    cls = type(obj)
    return {"name": getattr(obj, "name", cls.__name__), "class": f"{cls.__module__}.{cls.__qualname__}",
            "fields": _jsonable_fields(obj)}  # fmt: skip


def run_meta(config: TrainConfig, env: Env, policy: Policy) -> dict[str, Any]:
    return {"config": config_to_dict(config), "env": describe(env), "policy": describe(policy)}


_BOOKKEEPING = ("update", "env_steps", "time_s")

Callback = Callable[[int, dict[str, float]], Any]
"""(update number, logged row) -> anything; returning True stops the run after a checkpoint."""

_CURVES = (
    ("success", ("success",)),
    ("steps taken", ("steps_taken",)),
    ("episode return", ("return",)),
    ("graph density", ("density_r",)),
    ("gate openness", ("gate",)),
    ("entropy", ("entropy",)),
    ("losses", ("action_loss", "value_loss")),
    ("env steps/s", ("env_sps",)),
)


class RunLogger:
    """CSV + TensorBoard + JSON summary + learning-curve PNG for one run directory."""

    def __init__(self, out_dir: pathlib.Path, start_update: int, steps_per_update: int,
                 start_env_steps: int | None = None):  # fmt: skip
        from tensorboardX import SummaryWriter

        self.out_dir = out_dir
        self.csv_path = out_dir / "metrics.csv"
        self.rows: list[dict[str, float]] = []
        if start_update > 0 and self.csv_path.exists():
            # Rows logged after the checkpoint we resume from are recomputed; drop them.
            with open(self.csv_path, newline="") as f:
                self.rows = [
                    {k: float(v) for k, v in r.items()}
                    for r in csv.DictReader(f)
                    if float(r["update"]) <= start_update
                ]
        self.columns: list[str] | None = list(self.rows[0]) if self.rows else None
        if self.columns is not None:
            self._rewrite_csv()
        else:
            self.csv_path.unlink(missing_ok=True)
        if start_env_steps is None:
            start_env_steps = start_update * steps_per_update
        purge = start_env_steps + 1 if start_update > 0 else None
        self.tb = SummaryWriter(str(out_dir / "tb"), purge_step=purge)

    def _rewrite_csv(self) -> None:
        tmp = self.csv_path.with_name(".metrics.csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns)
            w.writeheader()
            w.writerows(self.rows)
        os.replace(tmp, self.csv_path)

    def log(self, row: dict[str, float]) -> None:
        if self.columns is None:
            self.columns = list(row)
            with open(self.csv_path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.columns).writeheader()
        self.rows.append(row)
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(row)
        step = int(row["env_steps"])
        for k, v in row.items():
            if k not in ("update", "env_steps") and math.isfinite(v):
                self.tb.add_scalar(f"train/{k}", v, global_step=step)

    def flush(self) -> None:
        self.tb.flush()

    def plot(self) -> pathlib.Path | None:
        """Learning curves against env steps (matplotlib's object API: no global pyplot state)."""
        if not self.rows:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        x = np.array([r["env_steps"] for r in self.rows])
        fig = Figure(figsize=(16, 7), layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, 4).ravel()
        for ax, (title, prefixes) in zip(axes, _CURVES, strict=True):
            for col in self.columns or ():
                if any(col == p or (p.endswith("_r") and col.startswith(p)) for p in prefixes):
                    ax.plot(x, [r[col] for r in self.rows], label=col)
            ax.set_title(title)
            ax.set_xlabel("env steps")
            if len(ax.lines) > 1:
                ax.legend(fontsize="small")
        path = self.out_dir / "learning_curves.png"
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=80)
        ckpt_lib.atomic_write_bytes(path, buf.getvalue())
        return path

    def close(self) -> None:
        self.tb.close()


def _row(update: int, env_steps: float, metrics: dict[str, np.ndarray], i: int, dt_per_update: float,
         elapsed: float) -> dict[str, float]:  # fmt: skip
    """The logged row of update `update` (the i-th of a chunk); env_steps counts the real steps so far."""
    row = {"update": float(update), "env_steps": float(env_steps), "time_s": elapsed}
    row["env_sps"] = float(metrics["batch_env_steps"][i]) / dt_per_update
    row["agent_sps"] = float(metrics["agent_steps"][i]) / dt_per_update
    for k, v in metrics.items():
        if k == "density":
            for r in range(v.shape[-1]):
                row[f"density_r{r}"] = float(v[i, r])
        elif k not in ("agent_steps", "batch_env_steps"):
            row[k] = float(v[i])
    return row


def _nanmean(values: Sequence[float]) -> float | None:
    """Mean of the finite values; None (JSON null) when there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else None


def _fmt(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.3g}"


def run_training(
    config: TrainConfig,
    env: Env,
    policy: Policy,
    out_dir: str | os.PathLike,
    *,
    resume: bool = False,
    progress: bool = True,
    callbacks: Sequence[Callback] = (),
    link_mask_fn: LinkMaskFn | None = None,
) -> dict[str, Any]:
    """Train with logging and checkpoints in `out_dir`; returns the JSON summary (also written).

    Writes out_dir/{metrics.csv, tb/, summary.json, learning_curves.png, config.json,
    checkpoints/<update>/}. resume=True continues from the latest checkpoint (bit-identical to an
    uninterrupted run with the same config); it starts fresh if there is none. Without resume an
    out_dir that already holds checkpoints is refused rather than overwritten.

    Raises OutputDirError (not writable / holds another run), ConfigMismatchError (resuming a
    checkpoint of another config, env or policy), CorruptCheckpointError.
    """
    out = ckpt_lib.ensure_writable_dir(out_dir)
    fns = make_train(config, env, policy, link_mask_fn=link_mask_fn)
    meta = run_meta(config, env, policy)
    ckpt = ckpt_lib.Checkpointer(out / "checkpoints", max_to_keep=config.keep_checkpoints)
    try:
        latest = ckpt.latest_step()
        if latest is not None and not resume:
            raise ckpt_lib.OutputDirError(
                f"{str(out)!r} already holds checkpoints (latest update {latest}); pass resume=True to "
                "continue that run or choose another output directory"
            )
        if latest is not None:
            saved = ckpt.read_meta(latest)
            ckpt_lib.check_meta(saved, meta, ignore=RESUMABLE_FIELDS)
            state, _ = ckpt.restore(jax.eval_shape(fns.init, jax.random.key(config.seed)), latest)
            start = (latest, int(saved.get("env_steps", latest * config.steps_per_update)))
        else:
            state = jax.jit(fns.init)(jax.random.key(config.seed))
            start = (0, 0)
        state = place_on_devices(config, state)
        ckpt_lib.atomic_write_text(out / "config.json", ckpt_lib.dumps(meta))
        return _loop(config, fns, state, start, out, ckpt, meta, progress, callbacks)
    finally:
        ckpt.close()


def place_on_devices(config: TrainConfig, state: TrainState) -> TrainState:
    """Shard the env batch over `config.num_devices` devices (no-op on one device)."""
    n = config.num_devices or jax.device_count()
    if n <= 1:
        return state
    from magic_mj.learn import distributed

    if n > jax.device_count():
        raise ValueError(f"num_devices={n} but only {jax.device_count()} devices are visible")
    mesh = distributed.make_mesh(jax.devices()[:n])
    return distributed.shard_train_state(state, mesh, (config.num_envs, config.pool_size))


def _loop(config, fns, state, start_at, out, ckpt, meta, progress, callbacks):
    from tqdm.auto import tqdm

    start, start_steps = start_at
    logger = RunLogger(out, start, config.steps_per_update, start_env_steps=start_steps)
    total = config.num_updates
    chunk_fns: dict[int, Any] = {}
    compile_s = 0.0

    def chunk(n):
        nonlocal compile_s
        if n not in chunk_fns:
            t0 = time.perf_counter()
            scan = jax.jit(lambda s: jax.lax.scan(lambda c, _: fns.update(c), s, None, length=n))
            chunk_fns[n] = scan.lower(state).compile()
            compile_s += time.perf_counter() - t0
        return chunk_fns[n]

    def save(u, st):
        ckpt.save(u, st, st.params, {**meta, "update": u, "env_steps": steps})

    bar = tqdm(total=total, initial=start, unit="upd", disable=not progress, dynamic_ncols=True)
    u, steps, train_s, stop = start, start_steps, 0.0, False
    # Wall time continues from the run we resume.
    t_start = time.perf_counter() - (logger.rows[-1]["time_s"] if logger.rows else 0.0)
    try:
        while u < total and not stop:
            next_ckpt = (u // config.checkpoint_every + 1) * config.checkpoint_every
            n = min(config.updates_per_chunk, next_ckpt - u, total - u)
            fn = chunk(n)
            t0 = time.perf_counter()
            state, metrics = fn(state)
            metrics = jax.device_get(metrics)
            dt = time.perf_counter() - t0
            train_s += dt
            for i in range(n):
                steps += int(metrics["batch_env_steps"][i])
                row = _row(u + i + 1, steps, metrics, i, dt / n, time.perf_counter() - t_start)
                if (u + i + 1) % config.log_every == 0 or u + i + 1 == total:
                    logger.log(row)
                for cb in callbacks:
                    stop = (cb(u + i + 1, row) is True) or stop
            u += n
            bar.update(n)
            bar.set_postfix_str(
                f"success {_fmt(row['success']) if 'success' in row else '-'} "
                f"steps {_fmt(row.get('steps_taken', math.nan))} return {_fmt(row.get('return', math.nan))} "
                f"{row['env_sps']:.0f} env-steps/s"
            )
            if u % config.checkpoint_every == 0 or u == total or stop:
                save(u, state)
                logger.flush()
                logger.plot()
    finally:
        bar.close()
        logger.close()

    last = logger.rows[-10:]
    summary = {
        **meta,
        "updates": u,
        "env_steps": steps,
        "resumed_from": start or None,
        "stopped_early": stop,
        "compile_s": compile_s,
        "train_s": train_s,
        "env_sps": (steps - start_steps) / train_s if train_s > 0 else math.nan,
        "final": {k: _nanmean([r[k] for r in last]) for k in (logger.columns or ()) if k not in _BOOKKEEPING},
        "files": {
            "csv": "metrics.csv",
            "tensorboard": "tb",
            "curves": "learning_curves.png",
            "checkpoints": "checkpoints",
        },
    }
    ckpt_lib.atomic_write_text(out / "summary.json", ckpt_lib.dumps(summary))
    return summary
