"""Experiment recipes and the runs they produce.

A recipe names everything needed to rebuild an experiment: the task and its overrides, the policy
method, preset and overrides, and the `TrainConfig`. `train/*.toml` holds the named recipes; a run
directory keeps its recipe in `recipe.json`, so evaluation and rendering rebuild env, policy and
parameters from the directory alone (`load_run`). `export_policy` writes a small, self-contained
copy (recipe + parameters) such as the pretrained demo policy shipped in `magic_mj/pretrained/`.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import tomllib
from typing import Any

from magic_mj.learn import checkpoint as ckpt_lib

POLICY_PRESETS = ("pp_medium", "pp_hard", "tj", "grf")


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

    def to_dict(self) -> dict[str, Any]:
        from magic_mj.learn.train import config_to_dict

        return {
            "task": self.task,
            "task_overrides": dict(self.task_overrides),
            "method": self.method,
            "policy_preset": self.policy_preset,
            "policy_overrides": dict(self.policy_overrides),
            "train": config_to_dict(self.train) if self.train is not None else None,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Recipe:
        from magic_mj.learn.train import TrainConfig

        unknown = set(d) - {"task", "task_overrides", "method", "policy_preset", "policy_overrides", "train"}
        if unknown:
            raise ValueError(f"recipe has unknown keys {sorted(unknown)}")
        train = d.get("train")
        return cls(
            task=d.get("task", "soccer-3v2"),
            task_overrides=tuple(sorted(_freeze(d.get("task_overrides") or {}).items())),
            method=d.get("method", "magic"),
            policy_preset=d.get("policy_preset"),
            policy_overrides=tuple(sorted(_freeze(d.get("policy_overrides") or {}).items())),
            train=_train_from_partial(train, TrainConfig),
        )


def _freeze(d: dict[str, Any]) -> dict[str, Any]:
    """Lists from JSON/TOML become tuples, so configs stay hashable."""
    return {k: tuple(_freeze_v(x) for x in v) if isinstance(v, list) else v for k, v in d.items()}


def _freeze_v(v):
    return tuple(v) if isinstance(v, list) else v


def _train_from_partial(d: dict[str, Any] | None, cls):
    """A TrainConfig from some (or all) of its fields: the learner's defaults, then the given ones."""
    from magic_mj.learn.ppo import PPOConfig

    d = dict(d or {})
    ppo = d.pop("ppo", None)
    learner = d.pop("learner", "reinforce")
    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - valid)
    if unknown:
        raise ValueError(f"unknown training field(s) {unknown}; valid: {sorted(valid)}")
    cfg = cls.for_learner(learner, **d)
    if ppo:
        cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(PPOConfig(), **ppo))
    return cfg


def load_recipe(path: str | pathlib.Path) -> Recipe:
    """A recipe from a TOML file (train/*.toml) or JSON (recipe.json)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recipe file at {str(path)!r}")
    text = path.read_text()
    try:
        d = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a valid {'TOML' if path.suffix == '.toml' else 'JSON'} recipe: {e}") from e
    return Recipe.from_dict(d)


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
    from magic_mj import policies

    preset = recipe.policy_preset or default_preset(recipe.task, recipe.method)
    config = None
    if preset is not None:
        if preset not in POLICY_PRESETS:
            raise ValueError(f"unknown policy preset {preset!r}; valid: {POLICY_PRESETS}")
        if recipe.method not in ("magic", "nocomm"):
            raise ValueError(f"policy presets are MAGIC configs; method {recipe.method!r} takes overrides only")
        config = getattr(policies, preset)()
    return policies.make_policy(
        recipe.method, config, obs_size=env.obs_size, action_spec=env.action_spec, **dict(recipe.policy_overrides)
    )


def with_task(recipe: Recipe, task: str | None = None, **task_overrides) -> Recipe:
    """`recipe` on another task (None: its own) with `task_overrides` merged over its own."""
    if task is None and not task_overrides:
        return recipe
    merged = {**dict(recipe.task_overrides), **task_overrides}
    return dataclasses.replace(recipe, task=task or recipe.task, task_overrides=tuple(sorted(merged.items())))


@dataclasses.dataclass
class LoadedRun:
    recipe: Recipe
    env: Any
    policy: Any
    params: Any
    path: pathlib.Path


def load_run(run_dir: str | pathlib.Path, step: int | None = None, task: str | None = None, **task_overrides) -> LoadedRun:
    """Rebuild env, policy and parameters from a run directory (or an exported policy).

    task / task_overrides evaluate the policy on another task (same observation layout needed).
    """
    run_dir = pathlib.Path(run_dir)
    recipe_path = run_dir / "recipe.json"
    if not recipe_path.is_file():
        raise FileNotFoundError(f"{str(run_dir)!r} is not a magic_mj run: it has no recipe.json")
    recipe = with_task(load_recipe(recipe_path), task, **task_overrides)
    env = build_env(recipe)
    policy = build_policy(recipe, env)
    import jax

    like = jax.eval_shape(lambda k: policy.init(k, env.n_agents), jax.random.key(0))
    if (run_dir / "params.msgpack").is_file():
        params = _read_params(run_dir / "params.msgpack", like)
    else:
        params = ckpt_lib.load_params(run_dir, step, like=like)
    _check_shapes(params, like, run_dir)
    return LoadedRun(recipe=recipe, env=env, policy=policy, params=params, path=run_dir)


def policy_source(policy: str = "run", run: str | None = None, task: str | None = None, **task_overrides):
    """What `magic-mj eval` and `render` act with: (env, algo name, make_actor(deterministic)) for
    a run directory (policy "run") or the scripted / random baseline of `task`."""
    from magic_mj import actors

    if policy == "run":
        if run is None:
            raise ValueError("give --run DIR, or --policy scripted|random with --task NAME")
        loaded = load_run(run, task=task, **task_overrides)

        def make_actor(deterministic: bool):
            return actors.policy_actor(loaded.policy, loaded.params, loaded.env, deterministic=deterministic)

        return loaded.env, loaded.recipe.method, make_actor
    if policy not in ("scripted", "random"):
        raise ValueError(f"unknown policy {policy!r}; choose run, scripted or random")
    from magic_mj.tasks.registry import make

    env = make(task or "soccer-3v2", **task_overrides)
    actor = actors.scripted_actor(env) if policy == "scripted" else actors.random_actor(env)
    return env, policy, lambda deterministic: actor


def _check_shapes(params, like, where) -> None:
    import jax

    got = [tuple(x.shape) for x in jax.tree.leaves(params)]
    want = [tuple(x.shape) for x in jax.tree.leaves(like)]
    if got != want:
        raise ValueError(
            f"{where}: the stored parameters do not fit this task's policy (observation or action size "
            "differs); evaluate on a task with the same layout"
        )


def _read_params(path: pathlib.Path, like):
    from flax import serialization

    try:
        return serialization.from_bytes(like, path.read_bytes())
    except Exception as e:  # msgpack raises several types for a damaged file
        raise ckpt_lib.CorruptCheckpointError(f"{path}: cannot read the parameters ({e})") from e


def write_recipe(run_dir: pathlib.Path, recipe: Recipe) -> None:
    ckpt_lib.atomic_write_text(run_dir / "recipe.json", json.dumps(recipe.to_dict(), indent=2, sort_keys=True))


def export_policy(run_dir: str | pathlib.Path, dest: str | pathlib.Path, step: int | None = None) -> pathlib.Path:
    """Copy a run's recipe and parameters (msgpack) into `dest`, a small self-contained policy."""
    from flax import serialization

    run = load_run(run_dir, step)
    dest = ckpt_lib.ensure_writable_dir(dest)
    write_recipe(dest, run.recipe)
    ckpt_lib.atomic_write_bytes(dest / "params.msgpack", serialization.to_bytes(run.params))
    summary = pathlib.Path(run_dir) / "summary.json"
    if summary.is_file():
        ckpt_lib.atomic_write_text(dest / "summary.json", summary.read_text())
    return dest


def pretrained_dir(name: str = "soccer-3v2-magic") -> pathlib.Path:
    from importlib import resources

    return pathlib.Path(str(resources.files("magic_mj").joinpath("pretrained", name)))
