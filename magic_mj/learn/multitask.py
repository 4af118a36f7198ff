"""Multi-task training across team sizes: MT-MAGIC (thesis eq. 4.6), Meta-MAGIC (eq. 4.7) and the
MT-TarMAC-IC3Net baseline, and fine-tuning from a multi-task checkpoint.

One policy and one value head (the method's, shared by all agents) are trained on a *task set*:
tasks that differ in team size (and episode length), with one observation layout and action
space. MAGIC and TarMAC-IC3Net process agents as a batch, so their parameters don't depend on the
number of agents (checked here). GA-Comm is refused, as in the thesis: the reference fixes its team
size at construction (`baselines/ga_comm.py`: `self.nagents = args.nagents` sizes its comm mask, its
hidden-state init and the reshapes of its forward) and its hard attention is a bi-LSTM that reads the
other agents as an ordered sequence, not a set.

Batching (`MultiTaskRecipe.batching`):
  "in_turn" (the thesis's scheme, section 4.4.4): a *round* is one update per task, the tasks in
    turn, each a batch of `train.num_envs x train.rollout_len` steps of that task alone (the
    learner is `make_train`'s update, so every TrainConfig mode applies); every task keeps its own
    envs, so its episodes run on between its turns (with cut="episodes" every update starts fresh
    whole episodes, as the reference). An epoch is `rounds_per_epoch` rounds (the thesis: 5 x M
    batches).
  "one_batch" (for the GPU): a round is ONE update on the batches of all tasks together. REINFORCE
    takes the tasks' losses weighted by their shares of the round's steps, which is exactly the
    loss of the union batch, with no padding. PPO joins the batches along the env axis, every task
    padded to `pad_agents` agent rows (`tasks.meta.PaddedEnv`: padding rows are not alive); that is
    refused where padding is not exact (`padding_is_exact`: MAGIC's reference attention without
    renormalisation lets every masked entry add exp(0) to a real agent's softmax denominator, so
    padding rows would change the real agents' outputs). The rollouts still run task after task
    (the tasks' states differ in shape); what is merged is the learning step.
Both take the same env steps per round; a run stops once `train.total_steps` env steps are done
(the batches' own count: with cut="episodes" a batch holds at least num_envs x rollout_len). Meta-MAGIC (`meta`) wraps every task in `tasks.meta.MetaEnv`:
meta-state inputs, hidden states kept across the episodes of a meta-episode.

Logs: per task `<label>/<metric>` (episode metrics and the learner's), and `avg/<metric>` the mean
over tasks. Recipes live in `train/mt-*.toml` and `train/meta-*.toml` (`load_multitask_recipe`).

    magic-mj train-multitask --config train/mt-magic-pp10-456.toml --out runs/mt
    magic-mj train-multitask --config train/mt-ft-pp10-3.toml --init-from runs/mt --out runs/ft
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from magic_mj import fileio
from magic_mj.learn import checkpoint as ckpt_lib
from magic_mj.learn import train as train_lib
from magic_mj.learn.rollout import RolloutState, Trajectory, refresh_reset_pool, rollout
from magic_mj.learn.stopping import GracefulStop
from magic_mj.policies.base import Policy
from magic_mj.tasks.base import Env
from magic_mj.tasks.meta import MetaConfig, MetaEnv, PaddedEnv

BATCHINGS: tuple[str, ...] = ("in_turn", "one_batch")
FIXED_TEAM_METHODS = {
    "gacomm": "GA-Comm fixes its team size (the reference's baselines/ga_comm.py sizes its masks and "
    "reshapes by args.nagents) and its hard attention reads the other agents as an ordered sequence",
}
RESUMABLE = tuple(f"config.train.{f.split('.', 1)[1]}" for f in train_lib.RESUMABLE_FIELDS) + (
    "config.init_from",
)


# ---------------------------------------------------------------------------------------------
# Task sets and recipes


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task of a set: a registry name, config overrides, and the label its metrics carry."""

    task: str
    overrides: tuple[tuple[str, Any], ...] = ()
    label: str = ""

    def __post_init__(self):
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"a task needs a registry name, got {self.task!r}")
        if not self.label:
            label = ",".join(f"{k}={v}" for k, v in self.overrides) or self.task
            object.__setattr__(self, "label", label)

    def build(self) -> Env:
        from magic_mj.tasks.registry import make

        return make(self.task, **dict(self.overrides))

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "overrides": dict(self.overrides), "label": self.label}

    @classmethod
    def parse(cls, value: Mapping[str, Any] | str) -> TaskSpec:
        """From a recipe table {task, overrides, label} or a string "name[:key=value,...]"."""
        if isinstance(value, str):
            name, _, rest = value.partition(":")
            pairs = [p.split("=", 1) for p in rest.split(",") if p.strip()]
            if any(len(p) != 2 for p in pairs):
                raise ValueError(f"task {value!r}: write overrides as name:key=value,key=value")
            return cls(name.strip(), tuple(sorted((k.strip(), _json_value(v)) for k, v in pairs)))
        unknown = set(value) - {"task", "overrides", "label"}
        if unknown:
            raise ValueError(f"task entry has unknown keys {sorted(unknown)}; valid: task, overrides, label")
        overrides = tuple(sorted((k, _frozen(v)) for k, v in (value.get("overrides") or {}).items()))
        return cls(value.get("task", ""), overrides, value.get("label", ""))


def _frozen(v: Any) -> Any:
    """Lists (from TOML/JSON) as tuples, nested too, so specs stay hashable."""
    return tuple(_frozen(x) for x in v) if isinstance(v, list | tuple) else v


def _json_value(raw: str) -> Any:
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw.strip()


@dataclasses.dataclass(frozen=True)
class MultiTaskRecipe:
    """Everything that decides a multi-task run (a `train/mt-*.toml` or `train/meta-*.toml`)."""

    tasks: tuple[TaskSpec, ...]
    unseen: tuple[TaskSpec, ...] = ()
    """Unseen tasks of the zero-/few-shot test (`magic-mj zeroshot`)."""
    method: str = "magic"
    policy_preset: str | None = None
    policy_overrides: tuple[tuple[str, Any], ...] = ()
    meta: MetaConfig | None = None
    """Meta-MAGIC: every task in a `MetaEnv` of this config; None: MT training."""
    batching: str = "in_turn"
    pad_agents: int = 0
    """one_batch: agent rows every task is padded to (0: the largest team of the set)."""
    rounds_per_epoch: int = 5
    init_from: str | None = None
    """Fine-tuning: a run directory whose latest parameters start this run."""
    train: train_lib.TrainConfig = train_lib.TrainConfig()

    def __post_init__(self):
        if not self.tasks:
            raise ValueError("the task set is empty: give at least one [[tasks]] entry")
        labels = [t.label for t in (*self.tasks, *self.unseen)]
        if len(set(labels)) != len(labels):
            raise ValueError(f"task labels must be unique, got {labels}")
        if self.batching not in BATCHINGS:
            raise ValueError(f"batching must be one of {BATCHINGS}, got {self.batching!r}")
        if self.method in FIXED_TEAM_METHODS:
            raise ValueError(
                f"{self.method} cannot train across team sizes: {FIXED_TEAM_METHODS[self.method]}"
            )
        if self.rounds_per_epoch < 1 or self.pad_agents < 0:
            raise ValueError("rounds_per_epoch must be >= 1 and pad_agents >= 0")
        if self.meta is not None and self.meta.returns == "episode":
            if self.train.learner != "reinforce":
                raise ValueError(
                    "meta returns = 'episode' (returns cut at inner episode ends) is a REINFORCE "
                    f"setting; PPO's GAE runs over the meta-episode, got learner {self.train.learner!r}"
                )
            if self.train.mean_ratio != 0:
                raise ValueError(
                    "meta returns = 'episode' cuts only the individual return chain: it needs "
                    f"train.mean_ratio = 0, got {self.train.mean_ratio}"
                )

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(t.label for t in self.tasks)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d.update(tasks=[t.to_dict() for t in self.tasks], unseen=[t.to_dict() for t in self.unseen],
                 policy_overrides=dict(self.policy_overrides), train=train_lib.config_to_dict(self.train),
                 meta=None if self.meta is None else dataclasses.asdict(self.meta))  # fmt: skip
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MultiTaskRecipe:
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise ValueError(f"multi-task recipe has unknown keys {unknown}; valid: {sorted(fields)}")
        d = dict(d)
        meta = d.get("meta")
        d.update(
            tasks=tuple(TaskSpec.parse(t) for t in d.get("tasks") or ()),
            unseen=tuple(TaskSpec.parse(t) for t in d.get("unseen") or ()),
            policy_overrides=tuple(sorted((d.get("policy_overrides") or {}).items())),
            meta=MetaConfig(**meta) if isinstance(meta, Mapping) else meta,
            train=train_config(d.get("train")),
        )
        return cls(**d)


def train_config(d: Mapping[str, Any] | None) -> train_lib.TrainConfig:
    """A TrainConfig from some of its fields: the learner's defaults, then the given ones."""
    d = dict(d or {})
    base = train_lib.config_to_dict(train_lib.TrainConfig.for_learner(d.pop("learner", "reinforce")))
    if isinstance(d.get("ppo"), Mapping):
        d["ppo"] = {**base["ppo"], **d["ppo"]}
    return train_lib.config_from_dict({**base, **d})


def load_multitask_recipe(path: str | pathlib.Path) -> MultiTaskRecipe:
    """A recipe from TOML (train/mt-*.toml) or JSON (a run's recipe.json)."""
    from magic_mj.runs import load_recipe_dict

    d = load_recipe_dict(path)
    return MultiTaskRecipe.from_dict(d)


def wrap_env(env: Env, meta: MetaConfig | None) -> Env:
    return env if meta is None else MetaEnv(env, meta)


def build_envs(recipe: MultiTaskRecipe) -> list[Env]:
    """The set's envs (in MetaEnv for Meta-MAGIC), checked to share one layout."""
    envs = [wrap_env(t.build(), recipe.meta) for t in recipe.tasks]
    check_task_set(envs, recipe.labels)
    return envs


def build_policy(recipe: MultiTaskRecipe, env: Env) -> Policy:
    from magic_mj import runs

    single = runs.Recipe(task=recipe.tasks[0].task, method=recipe.method, policy_preset=recipe.policy_preset,
                         policy_overrides=recipe.policy_overrides)  # fmt: skip
    return runs.build_policy(single, env)


def check_task_set(envs: Sequence[Env], labels: Sequence[str]) -> None:
    """ValueError unless the envs share one observation size and action space (and exist)."""
    if not envs:
        raise ValueError("the task set is empty: give at least one task")
    layouts = {(e.obs_size, e.action_spec) for e in envs}
    if len(layouts) > 1:
        what = ", ".join(f"{lb} ({e.name}): obs {e.obs_size}, {e.action_spec.kind} x{e.action_spec.size}"
                         for lb, e in zip(labels, envs, strict=True))  # fmt: skip
        raise ValueError(
            f"the task set mixes observation layouts or action spaces ({what}); one policy needs one "
            "layout: pad every task's observation to the same team sizes"
        )


def check_unseen(env: Env, obs_size: int, trained: Sequence[Env], label: str) -> None:
    """ValueError unless a trained policy of observation size `obs_size` can act on `env`."""
    if env.obs_size == obs_size:
        return
    pad = max(e.n_agents for e in trained)
    if env.n_agents > pad:
        raise ValueError(
            f"unseen task {label} ({env.name}): its team of {env.n_agents} agent rows exceeds the padding of the "
            f"training set's observation layout ({pad} rows; observation {env.obs_size} vs {obs_size})"
        )
    raise ValueError(
        f"unseen task {label} ({env.name}): observation size {env.obs_size} differs from the trained "
        f"policy's {obs_size}; the unseen task needs the training set's layout"
    )


def check_agent_agnostic(policy: Policy, team_sizes: Sequence[int]) -> None:
    """ValueError if the policy's parameter shapes depend on the number of agents."""

    def shapes(n: int) -> tuple:
        params = jax.eval_shape(lambda k: policy.init(k, n), jax.random.key(0))
        return tuple(tuple(x.shape) for x in jax.tree.leaves(params))

    if len({shapes(n) for n in sorted(set(team_sizes))}) > 1:
        raise ValueError(
            f"{policy.name}'s parameters depend on the team size; it cannot train across team sizes"
        )


# ---------------------------------------------------------------------------------------------
# The pure functions


@struct.dataclass
class MultiTaskState:
    """The whole state of a multi-task run (a pytree: checkpoints and vmaps over seeds)."""

    params: Any
    opt_state: Any
    rollouts: tuple[RolloutState, ...]
    """One per task: its envs, episodes and carries continue between its turns."""
    key: jax.Array
    update: jax.Array
    """[] int32 rounds done."""
    task_updates: jax.Array
    """[M] int32 updates whose batch held task m."""


class MultiTaskFns(NamedTuple):
    init: Callable[[jax.Array], MultiTaskState]
    round: Callable[[MultiTaskState], tuple[MultiTaskState, dict[str, jax.Array]]]
    """One round; metrics `<label>/<name>` (density [n_rounds], the rest scalars)."""
    optimizer: Any
    steps_per_round: int
    """Env steps of a round (num_envs x rollout_len per task)."""
    turns: tuple[Callable[[MultiTaskState], tuple[MultiTaskState, dict[str, jax.Array]]], ...] = ()
    """in_turn: the tasks' updates of a round, in order (`round` = `advance` after all of them); the
    driver compiles them apart, so a round never holds more than one task's batch in memory."""


def _prefixed(label: str, metrics: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
    return {f"{label}/{k}": v for k, v in metrics.items()}


def make_multitask_train(
    config: train_lib.TrainConfig,
    envs: Sequence[Env],
    policy: Policy,
    labels: Sequence[str],
    *,
    batching: str = "in_turn",
    pad_agents: int = 0,
) -> MultiTaskFns:
    """Pure init / round functions for a task set (see the module docstring)."""
    check_task_set(envs, labels)
    check_agent_agnostic(policy, [e.n_agents for e in envs])
    if batching == "one_batch" and config.learner == "ppo":
        envs = _padded(envs, labels, policy, pad_agents)
    elif batching not in BATCHINGS:
        raise ValueError(f"batching must be one of {BATCHINGS}, got {batching!r}")
    fns = [train_lib.make_train(config, e, policy) for e in envs]
    optimizer = train_lib.make_optimizer(config)
    n_tasks = len(envs)

    def init(key: jax.Array) -> MultiTaskState:
        keys = jax.random.split(key, n_tasks + 1)
        first = [f.init(k) for f, k in zip(fns, keys[:-1], strict=True)]
        return MultiTaskState(
            params=first[0].params, opt_state=first[0].opt_state, rollouts=tuple(s.rollout for s in first),
            key=keys[-1], update=jnp.zeros((), jnp.int32), task_updates=jnp.zeros(n_tasks, jnp.int32),
        )  # fmt: skip

    def turn(m: int):
        """Task m's update of a round (the state's key and round counter are left to `advance`)."""

        def step(state: MultiTaskState):
            ts = train_lib.TrainState(params=state.params, opt_state=state.opt_state, rollout=state.rollouts[m],
                                      key=jax.random.fold_in(state.key, m), update=state.update)  # fmt: skip
            ts, met = fns[m].update(ts)
            rollouts = (*state.rollouts[:m], ts.rollout, *state.rollouts[m + 1 :])
            new = state.replace(params=ts.params, opt_state=ts.opt_state, rollouts=rollouts,
                                task_updates=state.task_updates.at[m].add(1))  # fmt: skip
            return new, _prefixed(labels[m], met)

        return step

    turns = tuple(turn(m) for m in range(n_tasks))

    def in_turn(state: MultiTaskState):
        metrics = {}
        # Tasks differ in array shapes, so their turns are unrolled at trace time (M is small).
        for step in turns:
            state, met = step(state)
            metrics.update(met)
        return advance(state), metrics

    one_batch = _one_batch_round(config, envs, policy, labels, optimizer) if batching == "one_batch" else None
    return MultiTaskFns(init=init, round=one_batch or in_turn, optimizer=optimizer,
                        steps_per_round=n_tasks * config.steps_per_update, turns=() if one_batch else turns)  # fmt: skip


def advance(state: MultiTaskState) -> MultiTaskState:
    """The end of a round: a new key, the round counter + 1."""
    return state.replace(key=jax.random.split(state.key)[0], update=state.update + 1)


def _padded(envs: Sequence[Env], labels: Sequence[str], policy: Policy, pad_agents: int) -> list[Env]:
    """The envs padded to one agent width (PPO's union batch joins them along the env axis)."""
    width = pad_agents or max(e.n_agents for e in envs)
    small = [lb for lb, e in zip(labels, envs, strict=True) if e.n_agents > width]
    if small:
        raise ValueError(f"pad_agents {width} is smaller than the team of task(s) {small}")
    if any(e.n_agents < width for e in envs) and not padding_is_exact(policy):
        raise ValueError(
            f"one_batch with ppo pads every task to {width} agent rows, and {policy.name}'s attention (the "
            "reference's masking without renormalisation) would let padding rows change the real agents' "
            "outputs: use batching in_turn, learner reinforce (no padding), or a MAGIC config with every "
            "GAT normalised (first/second/gat_encoder_normalize) or variant 'paper'"
        )
    return [PaddedEnv(e, width) if e.n_agents < width else e for e in envs]


def concat_envs(trajs: Sequence[Trajectory]) -> Trajectory:
    """Trajectories of equal T and agent rows joined along the env axis (axis 1; 0 for the
    per-env init_carry and last_value)."""
    parts = {}
    for f in dataclasses.fields(Trajectory):
        axis = 0 if f.name in ("init_carry", "last_value") else 1
        parts[f.name] = jax.tree.map(
            lambda *xs, a=axis: jnp.concatenate(xs, a), *[getattr(t, f.name) for t in trajs]
        )
    return Trajectory(**parts)


def union_learner(config: train_lib.TrainConfig, spec, policy: Policy, optimizer):
    """(params, opt_state, trajectories of every task, key) -> one update on their union.

    REINFORCE: the tasks' losses weighted by their shares of the round's loss steps, which is the
    loss of the union batch (each loss is a sum over its steps divided by its step count), so no
    padding is needed. PPO: its update on the trajectories joined along the env axis.
    """
    from magic_mj.learn.ppo import ppo_update
    from magic_mj.learn.reinforce import reinforce_loss

    names = ("gamma", "value_coeff", "entropy_coef", "detach_gap", "cut", "message_noise")
    shared = {k: getattr(config, k) for k in names}
    shared.update(truncation=config.resolved_truncation, bound=config.action_bound)
    if config.learner == "ppo":
        ppo = functools.partial(
            ppo_update, policy=policy, spec=spec, optimizer=optimizer, config=config.ppo, **shared
        )
        return lambda params, opt_state, trajs, key: ppo(params, opt_state, concat_envs(trajs), key)
    loss_kw = dict(shared, mean_ratio=config.mean_ratio, loss_alive=config.resolved_loss_alive)

    def union_loss(params, trajs):
        counts = [loss_steps(t, config.cut) for t in trajs]
        parts = [reinforce_loss(params, policy, spec, t, **loss_kw) for t in trajs]
        total = sum(counts)
        metrics = {
            k: sum(m[k] * c for (_, m), c in zip(parts, counts, strict=True)) / total for k in parts[0][1]
        }
        return metrics["loss"], metrics

    def learn(params, opt_state, trajs, key):
        (_, metrics), grads = jax.value_and_grad(union_loss, has_aux=True)(params, trajs)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (
            optax.apply_updates(params, updates),
            opt_state,
            {**metrics, "grad_norm": optax.tree.norm(grads)},
        )

    return learn


def loss_steps(traj: Trajectory, cut: str) -> jax.Array:
    """[] float32 the env steps REINFORCE's loss of `traj` divides by (`reinforce_loss`'s n_steps)."""
    from magic_mj.learn.returns import episode_ends_in_batch

    valid = episode_ends_in_batch(traj.done) if cut == "mask" else jnp.ones(traj.done.shape, bool)
    if traj.step_valid is not None:
        valid = valid & traj.step_valid
    return jnp.maximum(valid.sum(), 1).astype(jnp.float32)


def padding_is_exact(policy: Policy) -> bool:
    """Whether agent rows that are not alive leave the real agents' outputs unchanged.

    Not so for MAGIC's reference attention without renormalisation (`policies/gat.py`: softmax of
    logits x adjacency, so every masked entry adds exp(0) to a real agent's denominator): false
    when a GAT in use has normalize off, unless variant="paper" (-inf masking) or communication is
    blocked. The other methods mask with -inf or average over the alive agents.
    """
    from magic_mj.policies.magic import MagicConfig

    cfg = getattr(policy, "config", None)
    if not isinstance(cfg, MagicConfig) or cfg.variant == "paper" or cfg.comm_blocked:
        return True
    encoder = cfg.use_gat_encoder and cfg.uses_scheduler
    return cfg.first_gat_normalize and cfg.second_gat_normalize and (cfg.gat_encoder_normalize or not encoder)


def _one_batch_round(config, envs, policy, labels, optimizer):
    """All tasks' batches in one update (`union_learner`)."""
    learn = union_learner(config, envs[0].action_spec, policy, optimizer)
    collect = _collector(config, envs, policy)

    def round_fn(state: MultiTaskState):
        keys = jax.random.split(jax.random.fold_in(state.key, len(envs)), 2 * len(envs) + 1)
        rollouts, trajs, metrics = [], [], {}
        for m, env in enumerate(envs):
            rs, traj = collect(env, state.params, state.rollouts[m], keys[2 * m], keys[2 * m + 1])
            rollouts.append(rs)
            trajs.append(traj)
            metrics.update(_prefixed(labels[m], train_lib.episode_stats(traj, env.metric_names)))
        params, opt_state, learn_metrics = learn(state.params, state.opt_state, trajs, keys[-1])
        metrics.update(_prefixed("all", learn_metrics))
        new = state.replace(params=params, opt_state=opt_state, rollouts=tuple(rollouts),
                            task_updates=state.task_updates + 1)  # fmt: skip
        return advance(new), metrics

    return round_fn


def _collector(config, envs, policy):
    """(env, params, rollout state, k_pool, k_roll) -> (rollout state, trajectory) as `make_train`
    collects a batch; every task's trajectory gets the same length, so they concatenate."""
    boot = config.resolved_truncation == "bootstrap"
    kw = dict(message_noise=config.message_noise, bootstrap_truncation=boot, bound=config.action_bound)
    if config.cut != "episodes":
        return lambda env, params, rs, k_pool, k_roll: rollout(
            env, policy, params, refresh_reset_pool(env, rs, k_pool), k_roll, config.rollout_len, **kw
        )
    from magic_mj.learn.rollout import episodes_scan_len, start_episodes

    length = max(episodes_scan_len(config.rollout_len, e.max_steps) for e in envs)

    def whole_episodes(env, params, rs, k_pool, k_roll):
        rs = start_episodes(env, policy, refresh_reset_pool(env, rs, k_pool), jax.random.fold_in(k_pool, 1))
        return rollout(env, policy, params, rs, k_roll, length, min_steps=config.rollout_len, **kw)

    return whole_episodes


# ---------------------------------------------------------------------------------------------
# Host-side driver


def run_multitask(
    recipe: MultiTaskRecipe,
    out_dir: str | pathlib.Path,
    *,
    resume: bool = False,
    progress: bool = True,
    callbacks: Sequence[train_lib.Callback] = (),
) -> dict[str, Any]:
    """Train the recipe with logging and checkpoints in `out_dir`; returns the JSON summary.

    Writes out_dir/{multitask.json (the recipe), config.json, metrics.csv, tb/, summary.json,
    learning_curves.png, checkpoints/<round>/}. resume=True continues from the latest checkpoint;
    without it a directory holding checkpoints is refused. `recipe.init_from` (fine-tuning) starts
    from that run's latest parameters with a fresh optimiser state.
    """
    out = ckpt_lib.ensure_writable_dir(out_dir)
    envs = build_envs(recipe)
    policy = build_policy(recipe, envs[0])
    fns = make_multitask_train(recipe.train, envs, policy, recipe.labels, batching=recipe.batching,
                               pad_agents=recipe.pad_agents)  # fmt: skip
    meta = {"config": recipe.to_dict(), "policy": train_lib.describe(policy),
            "env": {lb: train_lib.describe(e) for lb, e in zip(recipe.labels, envs, strict=True)}}  # fmt: skip
    ckpt = ckpt_lib.Checkpointer(out / "checkpoints", max_to_keep=recipe.train.keep_checkpoints)
    try:
        state, start = _start_state(recipe, fns, ckpt, meta, resume, out)
        ckpt_lib.atomic_write_text(out / "multitask.json", ckpt_lib.dumps(recipe.to_dict()))
        ckpt_lib.atomic_write_text(out / "config.json", ckpt_lib.dumps(meta))
        return _loop(recipe, fns, state, start, out, ckpt, meta, progress, callbacks)
    finally:
        ckpt.close()


def _start_state(recipe, fns, ckpt, meta, resume, out):
    """(state, (round, env steps)) to start from: the latest checkpoint, or fresh (fine-tuned)."""
    key = jax.random.key(recipe.train.seed)
    found = ckpt_lib.resume_point(
        ckpt, meta, fns.init, key, resume=resume, out=out, ignore=RESUMABLE, unit="round"
    )
    if found is not None:
        state, latest, saved = found
        return state, (latest, int(saved.get("env_steps", latest * fns.steps_per_round)))
    state = jax.jit(fns.init)(key)
    if recipe.init_from:
        params = load_init_params(recipe.init_from, state.params)
        state = state.replace(params=params, opt_state=fns.optimizer.init(params))
    return state, (0, 0)


def load_init_params(run_dir: str | pathlib.Path, like: Any) -> Any:
    """The latest parameters of `run_dir`, which must fit `like` (this recipe's policy)."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "checkpoints").is_dir():
        raise FileNotFoundError(f"init_from {str(run_dir)!r} is not a run directory with checkpoints")
    try:
        params = ckpt_lib.load_params(run_dir, like=like)
    except ckpt_lib.CorruptCheckpointError as e:
        raise ValueError(
            f"init_from {str(run_dir)!r}: its parameters do not fit this recipe's policy ({e})"
        ) from e
    from magic_mj import runs

    if not runs.same_shapes(params, like):
        raise ValueError(
            f"init_from {str(run_dir)!r}: its parameters do not fit this recipe's policy (method, preset, "
            "observation size or Meta-MAGIC inputs differ)"
        )
    return params


def _row(recipe, r, steps, metrics, i, elapsed) -> dict[str, float]:
    """The logged row of round r (the i-th of a chunk)."""
    row = {"update": float(r), "epoch": r / recipe.rounds_per_epoch, "env_steps": float(steps),
           "time_s": elapsed}  # fmt: skip
    for k, v in metrics.items():
        name = k.rsplit("/", 1)[-1]
        if name == "density":
            row.update({f"{k}_r{j}": float(v[i, j]) for j in range(v.shape[-1])})
        elif name not in ("agent_steps", "batch_env_steps"):
            row[k] = float(v[i])
    for name in ("success", "steps_taken", "return", "episodes"):
        row[f"avg/{name}"] = _nanmean([row.get(f"{lb}/{name}", math.nan) for lb in recipe.labels])
    return row


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _round_steps(recipe, fns, metrics, i) -> int:
    """Env steps of round i of a chunk (the batches' own count where the learner reports one)."""
    counts = [metrics.get(f"{lb}/batch_env_steps") for lb in recipe.labels]
    if any(c is None for c in counts):
        return fns.steps_per_round
    return int(sum(float(c[i]) for c in counts))


def _loop(recipe, fns, state, start_at, out, ckpt, meta, progress, callbacks):
    """Rounds in compiled chunks until `train.total_steps` env steps (the batches' real count), with
    a checkpoint every `train.checkpoint_every` rounds and at the end."""
    from tqdm.auto import tqdm

    cfg = recipe.train
    start, steps = start_at
    logger = train_lib.RunLogger(out, start, fns.steps_per_round)
    chunks = _Chunks(fns)
    bar = tqdm(total=cfg.total_steps, initial=steps, unit="step", disable=not progress, dynamic_ncols=True)
    r, train_s, stop = start, 0.0, False
    t_start = time.perf_counter() - (logger.rows[-1]["time_s"] if logger.rows else 0.0)
    graceful = GracefulStop().__enter__()  # SIGTERM / Ctrl-C: finish the chunk, checkpoint, stop
    try:
        while steps < cfg.total_steps and not stop:
            left = math.ceil((cfg.total_steps - steps) / fns.steps_per_round)
            n = min(cfg.updates_per_chunk, (r // cfg.checkpoint_every + 1) * cfg.checkpoint_every - r, left)
            t0 = time.perf_counter()
            state, metrics = chunks(n, state)
            metrics = jax.device_get(metrics)
            dt = time.perf_counter() - t0
            train_s += dt
            before = steps
            for i in range(n):
                done = _round_steps(recipe, fns, metrics, i)
                steps += done
                row = {**_row(recipe, r + i + 1, steps, metrics, i, time.perf_counter() - t_start),
                       "env_sps": done / (dt / n)}  # fmt: skip
                stop = any([cb(r + i + 1, row) is True for cb in callbacks]) or stop
                stop = stop or (i == n - 1 and graceful.requested is not None)
                last = i == n - 1 and (stop or steps >= cfg.total_steps)
                if (r + i + 1) % cfg.log_every == 0 or last:
                    logger.log(row)
            r += n
            bar.update(steps - before)
            bar.set_postfix_str(f"steps {row['avg/steps_taken']:.3g} success {row['avg/success']:.3g} "
                                f"{row['env_sps']:.0f} env-steps/s")  # fmt: skip
            if r % cfg.checkpoint_every == 0 or steps >= cfg.total_steps or stop:
                ckpt.save(r, state, state.params, {**meta, "update": r, "env_steps": steps})
                logger.flush()
                plot_curves(logger.rows, recipe.labels, out / "learning_curves.png")
    finally:
        graceful.__exit__()
        bar.close()
        logger.close()
    meta = {**meta, "stopped_by": graceful.requested}
    return _summary(
        recipe, logger, meta, r, (start_at[1], steps), start, stop, (chunks.compile_s, train_s), out
    )


class _Chunks:
    """`n` rounds as compiled code, compiled once per n: one lax.scan of `round`, or (in_turn) the
    tasks' updates compiled apart and called in turn, so only one task's batch is live at a time."""

    def __init__(self, fns: MultiTaskFns):
        self.fns, self.compiled, self.compile_s = fns, {}, 0.0

    def _compile(self, key, fn, state):
        if key not in self.compiled:
            t0 = time.perf_counter()
            self.compiled[key] = jax.jit(fn).lower(state).compile()
            self.compile_s += time.perf_counter() - t0
        return self.compiled[key]

    def __call__(self, n: int, state: MultiTaskState):
        if not self.fns.turns:
            scan = lambda s: jax.lax.scan(lambda c, _: self.fns.round(c), s, None, length=n)  # noqa: E731
            return self._compile(n, scan, state)(state)
        rows = []
        for _ in range(n):
            metrics = {}
            for m, turn in enumerate(self.fns.turns):
                state, met = self._compile(("turn", m), turn, state)(state)
                metrics.update(met)
            state = self._compile("advance", advance, state)(state)
            rows.append(metrics)
        return state, jax.tree.map(lambda *xs: jnp.stack(xs), *rows)


def _summary(recipe, logger, meta, r, step_range, start, stop, times, out) -> dict[str, Any]:
    (start_steps, steps), (compile_s, train_s) = step_range, times
    last = logger.rows[-10:]
    final = {k: _nanmean([row[k] for row in last]) for k in (logger.columns or ())
             if k not in ("update", "epoch", "env_steps", "time_s")}  # fmt: skip
    summary = {
        **meta, "rounds": r, "epochs": r / recipe.rounds_per_epoch, "env_steps": steps,
        "resumed_from": start or None, "stopped_early": stop, "compile_s": compile_s, "train_s": train_s,
        "env_sps": (steps - start_steps) / train_s if train_s > 0 else math.nan,
        "final": {k: (v if math.isfinite(v) else None) for k, v in final.items()},
        "files": {"csv": "metrics.csv", "tensorboard": "tb", "curves": "learning_curves.png",
                  "checkpoints": "checkpoints", "recipe": "multitask.json"},
    }  # fmt: skip
    ckpt_lib.atomic_write_text(out / "summary.json", ckpt_lib.dumps(summary))
    return summary


def plot_curves(rows: Sequence[Mapping[str, float]], labels: Sequence[str], path: pathlib.Path) -> None:
    """Per-task success, steps taken and return, and the losses, against env steps (PNG)."""

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not rows:
        return
    x = np.array([row["env_steps"] for row in rows])
    fig = Figure(figsize=(16, 4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4)
    for ax, name in zip(axes, ("steps_taken", "success", "return", "loss"), strict=True):
        for lb in (*labels, "avg", "all"):
            if f"{lb}/{name}" in rows[0]:
                ax.plot(x, [row[f"{lb}/{name}"] for row in rows], label=lb, lw=2 if lb == "avg" else 1)
        ax.set_title(name.replace("_", " "))
        ax.set_xlabel("env steps")
        if ax.lines:
            ax.legend(fontsize="small")
    fileio.save_figure(fig, path, dpi=80)


@dataclasses.dataclass
class LoadedMultiTask:
    recipe: MultiTaskRecipe
    envs: list[Env]
    policy: Policy
    params: Any
    path: pathlib.Path


def load_multitask_run(run_dir: str | pathlib.Path, step: int | None = None) -> LoadedMultiTask:
    """Rebuild a multi-task run's recipe, task envs, policy and parameters (latest round or `step`)."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "multitask.json").is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a multi-task run: it has no multitask.json")
    recipe = load_multitask_recipe(run_dir / "multitask.json")
    envs = build_envs(recipe)
    policy = build_policy(recipe, envs[0])
    like = jax.eval_shape(lambda k: policy.init(k, envs[0].n_agents), jax.random.key(0))
    params = ckpt_lib.load_params(run_dir, step, like=like)
    return LoadedMultiTask(recipe=recipe, envs=envs, policy=policy, params=params, path=run_dir)


def recipe_with(recipe: MultiTaskRecipe, *, seed=None, total_steps=None, batching=None, init_from=None,
                train_override: Sequence[str] = ()) -> MultiTaskRecipe:  # fmt: skip
    """`recipe` with command-line overrides applied (and validated)."""
    train = train_lib.config_to_dict(recipe.train)
    for item in train_override:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ValueError(f"train override {item!r} must look like key=value")
        train[key.strip().replace("-", "_")] = _json_value(raw)
    train.update({k: v for k, v in (("seed", seed), ("total_steps", total_steps)) if v is not None})
    changes = {k: v for k, v in (("batching", batching), ("init_from", init_from)) if v is not None}
    return dataclasses.replace(recipe, train=train_lib.config_from_dict(train), **changes)
