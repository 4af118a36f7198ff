"""Experiment recipes, their assembly into env + policy, and the run directories they produce.

A recipe names everything needed to rebuild an experiment: the task and its overrides, the policy
method, preset and overrides, and the `TrainConfig`. `train/*.toml` holds the named recipes; a run
directory keeps the recipe it ran in `recipe.json`, so evaluation and rendering rebuild env,
policy and parameters from the directory alone (`load_run`).

- `Recipe.from_dict` type-checks every value (`magic_mj.config`): a wrong type names the key, the
  value and the expected type in one line.
- `assemble(recipe)` is the one place an experiment is built: env, policy, and the policy-side
  message perturbations of the task's `randomize` config (a link-mask function for message
  dropout; message noise resolved into `recipe.train.message_noise`). Train, eval, render and
  robustness all build through it, and the recipe it returns is the one that runs.
- `export_policy` writes a small, self-contained copy (recipe + parameters) such as the
  pretrained demo policy shipped in `magic_mj/pretrained/`.

Run directories (what `magic-mj train` writes and checks) are `magic_mj.training_runs`.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import tomllib
from collections.abc import Callable, Mapping
from typing import Any

from magic_mj import config as config_lib
from magic_mj import fileio

POLICY_PRESETS = ("pp_medium", "pp_hard", "tj", "grf")
RECIPE_KEYS = ("task", "task_overrides", "method", "policy_preset", "policy_overrides", "train", "init_from")


@dataclasses.dataclass(frozen=True)
class Recipe:
    task: str = "soccer-3v2"
    task_overrides: tuple[tuple[str, Any], ...] = ()
    method: str = "magic"
    policy_preset: str | None = None
    """One of POLICY_PRESETS for MAGIC-family methods (None: the task family's default)."""
    policy_overrides: tuple[tuple[str, Any], ...] = ()
    train: Any = None
    """A magic_mj.learn.train.TrainConfig (None: its defaults)."""
    init_from: str | None = None
    """Fine-tuning: a run directory or exported policy whose parameters a new run starts from (the
    optimiser state starts fresh; `init_params`). None: parameters initialised from the seed."""

    def to_dict(self) -> dict[str, Any]:
        from magic_mj.learn.train import config_to_dict

        d = {
            "task": self.task,
            "task_overrides": dict(self.task_overrides),
            "method": self.method,
            "policy_preset": self.policy_preset,
            "policy_overrides": dict(self.policy_overrides),
            "train": config_to_dict(self.train) if self.train is not None else None,
        }
        if self.init_from is not None:  # recipes without it keep the layout they always had
            d["init_from"] = self.init_from
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Recipe:
        """A recipe from a TOML/JSON table; ConfigError (one line) for unknown keys or wrong types."""
        if not isinstance(d, Mapping):
            raise config_lib.ConfigError(f"a recipe is a table of {', '.join(RECIPE_KEYS)}, got {d!r}")
        unknown = sorted(set(d) - set(RECIPE_KEYS))
        if unknown:
            raise config_lib.ConfigError(f"recipe has unknown keys {unknown}; valid: {list(RECIPE_KEYS)}")
        for key, kind in (("task_overrides", "table"), ("policy_overrides", "table"), ("train", "table")):
            if d.get(key) is not None and not isinstance(d[key], Mapping):
                raise config_lib.ConfigError(f"recipe: {key} = {d[key]!r}: expected a {kind}")
        task = config_lib.coerce(d.get("task", "soccer-3v2"), str, "task", "recipe")
        method = config_lib.coerce(d.get("method", "magic"), str, "method", "recipe")
        preset = config_lib.coerce(d.get("policy_preset"), str | None, "policy_preset", "recipe")
        return cls(
            task=task,
            task_overrides=_frozen_items(d.get("task_overrides")),
            method=method,
            policy_preset=preset,
            policy_overrides=_frozen_items(d.get("policy_overrides")),
            train=train_config(d.get("train")),
            init_from=config_lib.coerce(d.get("init_from"), str | None, "init_from", "recipe"),
        )


def _frozen_items(d: Mapping[str, Any] | None) -> tuple[tuple[str, Any], ...]:
    """Sorted (key, value) pairs with lists as tuples, so recipes stay hashable."""
    return tuple(sorted((str(k), _freeze(v)) for k, v in (d or {}).items()))


def _freeze(v: Any) -> Any:
    if isinstance(v, list | tuple):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, Mapping):
        return {k: _freeze(x) for k, x in v.items()}
    return v


def train_config(d: Mapping[str, Any] | None):
    """A TrainConfig from some (or all) of its fields, typed: the learner's defaults
    (`TrainConfig.for_learner`), then the given values (nested `ppo` table included)."""
    from magic_mj.learn.train import TrainConfig

    d = dict(d or {})
    learner = config_lib.coerce(d.pop("learner", "reinforce"), config_lib.field_types(TrainConfig)["learner"],
                                "learner", "train")  # fmt: skip
    cfg = config_lib.replace(TrainConfig.for_learner(learner), d, where="train")
    _check_train(cfg)
    return cfg


def _check_train(cfg) -> None:
    """What TrainConfig.__post_init__ does not check yet (listed for it in the lead's report)."""
    checks = (
        (cfg.seed >= 0, f"seed must be >= 0, got {cfg.seed}"),
        (cfg.num_devices >= 0, f"num_devices must be >= 0 (0: all), got {cfg.num_devices}"),
        (cfg.value_coeff >= 0 and cfg.entropy_coef >= 0, "value_coeff and entropy_coef must be >= 0"),
        (cfg.message_noise >= 0, f"message_noise must be >= 0, got {cfg.message_noise}"),
        (0 < cfg.rmsprop_decay < 1, f"rmsprop_decay must be in (0, 1), got {cfg.rmsprop_decay}"),
        (cfg.rmsprop_eps > 0 and cfg.adam_eps > 0, "rmsprop_eps and adam_eps must be > 0"),
    )
    for ok, what in checks:
        if not ok:
            raise config_lib.ConfigError(f"train: {what}")
    _check_finite(cfg, "train")
    # Sizes past these overflow int32 indices and counters, or JAX's keys, long before memory.
    limits = (("num_envs", MAX_ENVS), ("reset_pool_size", MAX_ENVS), ("rollout_len", MAX_ROLLOUT_LEN),
              ("total_steps", MAX_TOTAL_STEPS), ("teacher_steps", MAX_TOTAL_STEPS), ("seed", 2**32 - 1),
              ("updates_per_chunk", 100_000), ("detach_gap", MAX_ROLLOUT_LEN), ("log_every", 2**31 - 1),
              ("checkpoint_every", 2**31 - 1), ("keep_checkpoints", 100_000), ("num_devices", 100_000))  # fmt: skip
    for name, limit in limits:
        if getattr(cfg, name) > limit:
            raise config_lib.ConfigError(f"train: {name} must be <= {limit:,}, got {getattr(cfg, name):,}")
    if cfg.steps_per_update > 2**31 - 1:
        raise config_lib.ConfigError(f"train: num_envs x rollout_len = {cfg.steps_per_update:,} env steps an update; "
                                     f"at most {2**31 - 1:,} (int32 indices)")  # fmt: skip
    ppo = cfg.ppo
    for name, limit in (("epochs", 10_000), ("num_minibatches", MAX_ENVS)):
        if isinstance(getattr(ppo, name, None), int) and getattr(ppo, name) > limit:
            raise config_lib.ConfigError(
                f"train: ppo.{name} must be <= {limit:,}, got {getattr(ppo, name):,}"
            )


MAX_ENVS = 2**24
MAX_ROLLOUT_LEN = 1_000_000
MAX_TOTAL_STEPS = 2**53


def _check_finite(cfg, where: str) -> None:
    """ConfigError naming the first float field of `cfg` (nested configs included) that is NaN or
    infinite: a config built in Python has not been through `config.coerce`."""
    import math

    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            _check_finite(v, f"{where}.{f.name}")
        elif isinstance(v, float) and not math.isfinite(v):
            raise config_lib.ConfigError(f"{where}: {f.name} = {v!r}: expected a finite number")


def check_fits_memory(exp: Experiment, available: int | None = None) -> None:
    """ConfigError (one line) when one update's rollout cannot fit: a lower bound of its size
    (observations and the per-agent step record of num_envs x rollout_len steps, float32) against
    the memory of the devices it runs on (host RAM on a CPU, the cards' memory on GPUs).
    `available`: bytes, for tests (default: measured)."""
    cfg = exp.recipe.train
    env = exp.env
    per_step = 4 * env.n_agents * (int(env.obs_size) + 8) + 64  # obs, action, logp, value, reward, masks
    need = cfg.steps_per_update * per_step
    if available is None:
        available = _memory_bytes(cfg.num_devices)
    if available and need > available:
        gib = 2**30
        raise config_lib.ConfigError(
            f"train: num_envs {cfg.num_envs:,} x rollout_len {cfg.rollout_len:,} on {env.name} needs at least "
            f"{need / gib:,.1f} GiB for one update's rollout, more than the {available / gib:,.1f} GiB here; "
            "lower num_envs or rollout_len"
        )


def _memory_bytes(num_devices: int = 0) -> int | None:
    """Memory the training can use: the devices' (GPU) or the host's RAM (CPU); None if unknown."""
    import os

    import jax

    devices = jax.local_devices()
    n = min(num_devices or len(devices), len(devices))
    if devices[0].platform != "cpu":
        try:
            limit = (devices[0].memory_stats() or {}).get("bytes_limit")
        except Exception:  # a backend without memory_stats
            limit = None
        return int(limit) * n if limit else None
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        return None


def load_recipe_dict(path: str | pathlib.Path) -> dict[str, Any]:
    """The raw table of a recipe file: TOML (train/*.toml) or JSON (recipe.json)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recipe file at {str(path)!r}")
    text = path.read_text()
    try:
        d = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        kind = "TOML" if path.suffix == ".toml" else "JSON"
        raise config_lib.ConfigError(f"{path}: not a valid {kind} recipe: {' '.join(str(e).split())}") from e
    if not isinstance(d, dict):
        raise config_lib.ConfigError(f"{path}: a recipe is a table, got {type(d).__name__}")
    return d


def load_recipe(path: str | pathlib.Path) -> Recipe:
    """A recipe from a TOML file (train/*.toml) or JSON (recipe.json)."""
    path = pathlib.Path(path)
    try:
        return Recipe.from_dict(load_recipe_dict(path))
    except config_lib.ConfigError as e:
        raise config_lib.ConfigError(e.args[0] if str(path) in e.args[0] else f"{path}: {e}") from None


def default_preset(task: str, method: str) -> str | None:
    if method not in ("magic", "nocomm"):
        return None
    if task.startswith("grid-pp-hard"):
        return "pp_hard"
    if task.startswith("grid-tj"):
        return "tj"
    if task.startswith("soccer"):
        return "grf"
    return "pp_medium"


def build_env(recipe: Recipe):
    from magic_mj.tasks.registry import make

    return make(recipe.task, **dict(recipe.task_overrides))


def build_policy(recipe: Recipe, env):
    """The recipe's policy for `env`; policy overrides are type-checked against the method's config."""
    from magic_mj import policies

    preset = recipe.policy_preset or default_preset(recipe.task, recipe.method)
    kwargs = dict(obs_size=env.obs_size, action_spec=env.action_spec)
    if preset is not None:
        if preset not in POLICY_PRESETS:
            raise ValueError(f"unknown policy preset {preset!r}; valid: {POLICY_PRESETS}")
        if recipe.method not in ("magic", "nocomm"):
            raise ValueError(
                f"policy presets are MAGIC configs; method {recipe.method!r} takes overrides only"
            )
        config = getattr(policies, preset)()
    else:
        config = policies.make_policy(recipe.method, **kwargs).config  # the method's default config
    config = config_lib.replace(config, dict(recipe.policy_overrides), where="policy")
    return policies.make_policy(recipe.method, config, **kwargs)


def with_task(recipe: Recipe, task: str | None = None, **task_overrides) -> Recipe:
    """`recipe` on another task (None: its own) with `task_overrides` merged over its own."""
    if task is None and not task_overrides:
        return recipe
    merged = {**dict(recipe.task_overrides), **task_overrides}
    return dataclasses.replace(recipe, task=task or recipe.task, task_overrides=_frozen_items(merged))


@dataclasses.dataclass(frozen=True)
class Experiment:
    """What a recipe builds (`assemble`)."""

    recipe: Recipe
    """The recipe that runs (message noise resolved into `train.message_noise`)."""
    env: Any
    policy: Any
    link_mask_fn: Callable | None
    """(key, one env's state) -> [n, n] link mask for message dropout, or None."""
    message_noise: float
    """Std of the Gaussian noise on every message the policy sends, as the task sets it (what
    evaluation applies; training uses `recipe.train.message_noise`, which includes it)."""


def assemble(
    recipe: Recipe, message_dropout: float | None = None, message_noise: float | None = None
) -> Experiment:
    """Env, policy and message perturbations of `recipe`: the one place an experiment is built.

    Message dropout and noise are task settings (`randomize` overrides) but act on the policy's
    messages, so they are turned into a link-mask function and a message-noise level here;
    a `train.message_noise` that disagrees with the task's is refused. `message_dropout` /
    `message_noise` replace the task's levels (robustness sweeps, also for tasks without a
    `randomize` config such as the grid worlds).
    """
    from magic_mj import randomize

    env = build_env(recipe)
    policy = build_policy(recipe, env)
    dr = env.randomization
    given = {
        k: v
        for k, v in (("message_dropout", message_dropout), ("message_noise", message_noise))
        if v is not None
    }
    dr = config_lib.replace(dr, given, where="messages")
    train = recipe.train if recipe.train is not None else train_config(None)
    if dr.message_noise > 0 and message_noise is None:
        if train.message_noise not in (0.0, dr.message_noise):
            raise config_lib.ConfigError(f"message_noise is {dr.message_noise} in the task overrides and "
                                         f"{train.message_noise} in train; give one")  # fmt: skip
        train = dataclasses.replace(train, message_noise=dr.message_noise)
    return Experiment(
        recipe=dataclasses.replace(recipe, train=train),
        env=env,
        policy=policy,
        link_mask_fn=randomize.link_mask_fn(dr),
        message_noise=float(dr.message_noise),
    )


@dataclasses.dataclass
class LoadedRun:
    recipe: Recipe
    env: Any
    policy: Any
    params: Any
    path: pathlib.Path
    experiment: Experiment | None = None


def read_run_recipe(run_dir: str | pathlib.Path) -> Recipe:
    """The recipe a run directory (or exported policy) was made with."""
    run_dir = pathlib.Path(run_dir)
    recipe_path = run_dir / "recipe.json"
    if not recipe_path.is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a magic_mj run: it has no recipe.json")
    return load_recipe(recipe_path)


def load_run(
    run_dir: str | pathlib.Path, step: int | None = None, task: str | None = None, **task_overrides
) -> LoadedRun:
    """Rebuild env, policy and parameters from a run directory (or an exported policy).

    task / task_overrides evaluate the policy on another task (same observation layout needed).
    """
    run_dir = pathlib.Path(run_dir)
    own = read_run_recipe(run_dir)
    try:
        exp = assemble(with_task(own, task, **task_overrides))
    except ValueError as e:
        if task is None or task == own.task or not own.task_overrides:
            raise
        raise config_lib.ConfigError(
            f"{run_dir}: its policy (trained on {own.task}) cannot act on {task} with the run's task overrides "
            f"({', '.join(k for k, _ in own.task_overrides)}): {' '.join(str(e).split())}"
        ) from None
    env, policy = exp.env, exp.policy
    if task is not None or task_overrides:
        _check_layout(build_env(own), env, run_dir)
    import jax

    from magic_mj.learn import checkpoint as ckpt_lib

    like = jax.eval_shape(lambda k: policy.init(k, env.n_agents), jax.random.key(0))
    if (run_dir / "params.msgpack").is_file():
        if step is not None:
            raise ValueError(f"{run_dir} is an exported policy (one set of parameters, no checkpoints): "
                             f"drop --step {step}, or give the run directory it was exported from")  # fmt: skip
        params = _read_params(run_dir / "params.msgpack", like)
    else:
        params = ckpt_lib.load_params(run_dir, step, like=like)
    _check_shapes(params, like, run_dir)
    return LoadedRun(recipe=exp.recipe, env=env, policy=policy, params=params, path=run_dir, experiment=exp)


def policy_source(policy: str = "run", run: str | None = None, task: str | None = None, **task_overrides):
    """What `magic-mj eval` and `render` act with: (env, algo name, make_actor(deterministic)) for
    a run directory (policy "run") or the scripted / random baseline of `task`. A run's actor
    applies the message dropout / noise of its (overridden) task."""
    from magic_mj import acting

    if policy == "run":
        if run is None:
            raise ValueError("give --run DIR, or --policy scripted|random with --task NAME")
        loaded = load_run(run, task=task, **task_overrides)
        return loaded.env, loaded.recipe.method, lambda d: run_actor(loaded.experiment, loaded.params, d)
    if policy not in ("scripted", "random"):
        raise ValueError(f"unknown policy {policy!r}; choose run, scripted or random")
    from magic_mj.tasks.registry import make

    env = make(task or "soccer-3v2", **task_overrides)
    actor = acting.scripted_actor(env) if policy == "scripted" else acting.random_actor(env)
    return env, policy, lambda deterministic: actor


def run_actor(exp: Experiment, params: Any, deterministic: bool):
    """The actor of `exp`'s policy with `params`, with its task's message dropout and noise and its
    recipe's action bound (what eval, render, robustness and checkpoint selection act with)."""
    from magic_mj import acting

    return acting.policy_actor(exp.policy, params, exp.env, deterministic=deterministic,
                               link_mask_fn=exp.link_mask_fn, message_noise=exp.message_noise,
                               bound=acting.recipe_bound(exp.recipe))  # fmt: skip


def init_params(exp: Experiment) -> Any:
    """The parameters `exp.recipe.init_from` names, checked to fit `exp`'s policy (None when the
    recipe has no init_from). FileNotFoundError / ValueError (one line) when the source is not a
    run or an exported policy, or was trained for another policy (method, preset, observation or
    action size)."""
    if exp.recipe.init_from is None:
        return None
    import jax

    source = pathlib.Path(exp.recipe.init_from)
    if not (source / "recipe.json").is_file():
        raise FileNotFoundError(
            f"init_from {str(source)!r} is not a run directory or exported policy (no recipe.json)"
        )
    loaded = load_run(source)
    like = jax.eval_shape(lambda k: exp.policy.init(k, exp.env.n_agents), jax.random.key(0))
    src, dst = loaded.recipe, exp.recipe
    if (
        src.method != dst.method
        or jax.tree.structure(loaded.params) != jax.tree.structure(like)
        or not same_shapes(loaded.params, like)
    ):
        raise ValueError(
            f"init_from {str(source)!r}: its parameters ({src.method} on {src.task}) do not fit this run's policy "
            f"({dst.method} on {dst.task}): method, preset, observation or action size differ"
        )
    return loaded.params


def _check_layout(trained, env, where) -> None:
    """ValueError naming both layouts when `env`'s per-agent observations or actions differ from
    those of the task the policy was trained on (`trained`): its parameters do not fit `env`."""
    a, b = trained.action_spec, env.action_spec
    if trained.obs_size == env.obs_size and a == b:
        return

    def layout(e, spec):
        act = f"{spec.kind} actions of shape {spec.shape}" + (
            f" in [0, {spec.n_actions})" if spec.kind == "discrete" else ""
        )
        return f"{e.name} ({e.obs_size} observations and {act} per agent)"

    raise ValueError(f"{where}: its policy was trained on {layout(trained, a)} and cannot act on {layout(env, b)}; "
                     "evaluate on a task with the same observation and action layout")  # fmt: skip


def same_shapes(params, like) -> bool:
    """Whether two parameter pytrees hold leaves of the same shapes, in order."""
    import jax

    return [tuple(x.shape) for x in jax.tree.leaves(params)] == [
        tuple(x.shape) for x in jax.tree.leaves(like)
    ]


def _check_shapes(params, like, where) -> None:
    if not same_shapes(params, like):
        raise ValueError(
            f"{where}: the stored parameters do not fit this task's policy (observation or action size "
            "differs); evaluate on a task with the same layout"
        )


def _read_params(path: pathlib.Path, like):
    from flax import serialization

    from magic_mj.learn import checkpoint as ckpt_lib

    try:
        return serialization.from_bytes(like, path.read_bytes())
    except Exception as e:  # msgpack raises several types for a damaged file
        raise ckpt_lib.CorruptCheckpointError(f"{path}: cannot read the parameters ({e})") from e


def recipe_text(recipe: Recipe) -> str:
    """recipe.json's content for `recipe`."""
    return fileio.dumps(recipe.to_dict())


def write_recipe(run_dir: pathlib.Path, recipe: Recipe) -> None:
    """Write `run_dir/recipe.json` atomically (left untouched when it already says the same)."""
    path = pathlib.Path(run_dir) / "recipe.json"
    text = recipe_text(recipe)
    if path.is_file() and path.read_text() == text:
        return
    fileio.atomic_write_text(path, text)


def export_policy(
    run_dir: str | pathlib.Path, dest: str | pathlib.Path, step: int | None = None
) -> pathlib.Path:
    """Copy a run's recipe and parameters (msgpack) into `dest`, a small self-contained policy."""
    from flax import serialization

    run = load_run(run_dir, step)
    dest = fileio.ensure_writable_dir(dest)
    write_recipe(dest, run.recipe)
    fileio.atomic_write_bytes(dest / "params.msgpack", serialization.to_bytes(run.params))
    summary = pathlib.Path(run_dir) / "summary.json"
    if summary.is_file():
        fileio.atomic_write_text(dest / "summary.json", summary.read_text())
    return dest


def _pretrained_root() -> pathlib.Path:
    from importlib import resources

    return pathlib.Path(str(resources.files("magic_mj").joinpath("pretrained")))


def pretrained_names() -> list[str]:
    """The policies shipped in magic_mj/pretrained."""
    return sorted(p.name for p in _pretrained_root().iterdir() if (p / "params.msgpack").is_file())


def pretrained_dir(name: str = "soccer-3v2-magic") -> pathlib.Path:
    path = _pretrained_root() / name
    if not (path / "params.msgpack").is_file():
        raise ValueError(f"no shipped policy {name!r}; choose from {pretrained_names()}")
    return path
