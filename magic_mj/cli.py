"""`magic-mj`: train, evaluate, render, benchmark and demo from the command line.

    magic-mj demo                                   # render the shipped MAGIC soccer policy
    magic-mj train --task soccer-3v2 --algo magic --learner ppo --out runs/soccer
    magic-mj eval --run runs/soccer --episodes 200 --json
    magic-mj render --run runs/soccer --episodes 4 --out soccer.mp4
    magic-mj render --policy scripted --task pursuit-5 --out pursuit.mp4
    magic-mj robustness --run runs/a --run runs/b --param mass --levels 0,0.1,0.2,0.4
    magic-mj bench --scene soccer-3v2 --fidelity planar --batch 8192 --json

Every subcommand has --help. Errors in what the user asked for end the program with a one-line
message (exit status 2), not a traceback.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys
from typing import Literal

import tyro


class UsageError(Exception):
    """A problem with what the user asked for; printed as one line."""


def _parse_overrides(items: tuple[str, ...], what: str) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"{what} override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        if isinstance(value, list):
            value = tuple(value)
        out[key.strip().replace("-", "_")] = value
    return out


def _setup_jax(cache: bool = True) -> None:
    """Settings for every command: a persistent compilation cache (MJX compiles take seconds)."""
    import jax

    if cache:
        path = os.environ.get("MAGIC_MJ_JAX_CACHE", str(pathlib.Path.home() / ".cache" / "magic_mj" / "jax"))
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# --- train ---------------------------------------------------------------------------------------


@dataclasses.dataclass
class Train:
    """Train a policy on a task and write logs, curves and checkpoints to --out."""

    out: str = "runs/default"
    """Run directory (created; must not hold another run unless --resume)."""
    config: str | None = None
    """A recipe TOML (e.g. train/soccer-3v2-magic-ppo.toml); flags below override it."""
    task: str | None = None
    """Task name (default soccer-3v2): soccer-NvM, pursuit-N, pursuit-evade-N, grid-pp-*, grid-tj-*."""
    algo: str | None = None
    """Policy method: magic, nocomm, commnet, ic3net, tarmac, gacomm (default magic)."""
    learner: Literal["reinforce", "ppo"] | None = None
    """reinforce (the thesis's algorithm) or ppo (default reinforce)."""
    num_envs: int | None = None
    total_steps: int | None = None
    rollout_len: int | None = None
    seed: int | None = None
    lr: float | None = None
    resume: bool = False
    """Continue the run in --out from its latest checkpoint."""
    time_budget: float | None = None
    """Stop (after a checkpoint) once training has run this many seconds."""
    task_override: tuple[str, ...] = ()
    """Task config overrides, key=value (e.g. kind=discrete decision_every=3 robot_mass=0.3)."""
    policy_override: tuple[str, ...] = ()
    """Policy config overrides, key=value (e.g. hid_size=64)."""
    train_override: tuple[str, ...] = ()
    """Other TrainConfig fields, key=value (e.g. entropy_coef=0.01 checkpoint_every=50)."""
    progress: bool = True
    num_devices: int | None = None
    """Shard the env batch over this many devices (default: all, over every host)."""
    coordinator: str | None = None
    """Multi-host: address host:port of process 0 (jax.distributed.initialize)."""
    num_processes: int | None = None
    process_id: int | None = None
    distributed: bool = False
    """Multi-host with JAX's cluster auto-detection (SLURM, Open MPI, ...) instead of the flags."""


def cmd_train(a: Train) -> int:
    if a.distributed or a.coordinator is not None:
        from magic_mj.learn import distributed

        distributed.initialize(a.coordinator, a.num_processes, a.process_id)
    from magic_mj import runs
    from magic_mj.learn import train as train_lib

    base = runs.load_recipe(a.config) if a.config else runs.Recipe()
    flat = {k: v for k, v in (("learner", a.learner), ("num_envs", a.num_envs), ("total_steps", a.total_steps),
                              ("rollout_len", a.rollout_len), ("seed", a.seed), ("lr", a.lr),
                              ("num_devices", a.num_devices)) if v is not None}  # fmt: skip
    flat.update(_parse_overrides(a.train_override, "train"))
    train_dict = train_lib.config_to_dict(base.train) if base.train is not None else {}
    if base.train is not None and "learner" in flat and flat["learner"] != base.train.learner:
        train_dict = {}  # a different learner starts from its own defaults
    train_dict.update(flat)
    recipe = runs.Recipe.from_dict(
        {
            "task": a.task or base.task,
            "task_overrides": {**dict(base.task_overrides), **_parse_overrides(a.task_override, "task")},
            "method": a.algo or base.method,
            "policy_preset": base.policy_preset,
            "policy_overrides": {**dict(base.policy_overrides), **_parse_overrides(a.policy_override, "policy")},
            "train": train_dict,
        }
    )
    env = runs.build_env(recipe)
    policy = runs.build_policy(recipe, env)
    out = pathlib.Path(a.out)
    from magic_mj.learn import checkpoint as ckpt_lib

    ckpt_lib.ensure_writable_dir(out)
    runs.write_recipe(out, recipe)
    callbacks = []
    if a.time_budget is not None:
        budget = a.time_budget
        callbacks.append(lambda u, row: row["time_s"] >= budget)
    from magic_mj import randomize

    dr = getattr(getattr(env, "cfg", None), "randomize", None)
    link_fn = randomize.link_mask_fn(dr) if dr is not None else None
    if dr is not None and dr.message_noise > 0 and recipe.train.message_noise == 0:
        recipe = dataclasses.replace(recipe, train=dataclasses.replace(recipe.train, message_noise=dr.message_noise))
    summary = train_lib.run_training(
        recipe.train, env, policy, out, resume=a.resume, progress=a.progress, callbacks=callbacks, link_mask_fn=link_fn
    )
    final = summary.get("final", {})
    print(json.dumps({"out": str(out), "updates": summary["updates"], "env_steps": summary["env_steps"],
                      "env_sps": summary["env_sps"], "success": final.get("success"),
                      "steps_taken": final.get("steps_taken"), "return": final.get("return")}))  # fmt: skip
    return 0


# --- eval ----------------------------------------------------------------------------------------


@dataclasses.dataclass
class Eval:
    """Evaluate a trained run (or a scripted/random baseline): success, steps taken, return,
    Robotarium feasibility rates and graph density, with IQM and 95% bootstrap intervals."""

    run: str | None = None
    """Run directory (or exported policy) to evaluate."""
    policy: Literal["run", "scripted", "random"] = "run"
    task: str | None = None
    """Evaluate on this task instead of the run's own (same observation layout)."""
    episodes: int = 200
    seeds: int = 1
    """Independent evaluation seeds (strata of the bootstrap)."""
    mode: Literal["both", "deterministic", "stochastic"] = "both"
    batch: int = 256
    json: bool = False
    """Print the full result as JSON."""
    out: str | None = None
    """Write results JSON (and marl-eval JSON beside it) here."""
    task_override: tuple[str, ...] = ()


def cmd_eval(a: Eval) -> int:
    from magic_mj import evaluate

    result = evaluate.evaluate_run(
        run=a.run, policy=a.policy, task=a.task, episodes=a.episodes, seeds=a.seeds, mode=a.mode,
        batch=a.batch, out=a.out, task_overrides=_parse_overrides(a.task_override, "task"),
    )  # fmt: skip
    print(json.dumps(result, indent=2) if a.json else evaluate.format_table(result))
    return 0


# --- render / demo -------------------------------------------------------------------------------


@dataclasses.dataclass
class Render:
    """Render episodes to MP4 (or GIF) with the communication graph drawn between robots."""

    out: str = "episodes.mp4"
    run: str | None = None
    policy: Literal["run", "scripted", "random"] = "run"
    task: str | None = None
    episodes: int = 1
    """K episodes are tiled into one video."""
    camera: str = "top"
    """top or perspective."""
    width: int = 640
    height: int = 480
    seed: int = 0
    deterministic: bool = False
    trails: bool = False
    fmt: Literal["mp4", "gif"] | None = None


def cmd_render(a: Render) -> int:
    from magic_mj import video  # main() selected the headless GL backend before any mujoco import

    path = video.render_to_file(
        out=a.out, run=a.run, policy=a.policy, task=a.task, episodes=a.episodes, camera=a.camera,
        width=a.width, height=a.height, seed=a.seed, deterministic=a.deterministic, trails=a.trails, fmt=a.fmt,
    )  # fmt: skip
    print(f"wrote {path}")
    return 0


@dataclasses.dataclass
class Demo:
    """Render the pretrained MAGIC soccer-3v2 policy shipped with magic_mj to an MP4."""

    out: str = "demo.mp4"
    episodes: int = 1
    camera: str = "top"
    seed: int = 0


def cmd_demo(a: Demo) -> int:
    from magic_mj import runs, video  # main() selected the headless GL backend

    path = video.render_to_file(out=a.out, run=str(runs.pretrained_dir()), policy="run", episodes=a.episodes,
                                camera=a.camera, seed=a.seed)  # fmt: skip
    print(f"wrote {path}")
    return 0


# --- robustness ----------------------------------------------------------------------------------


@dataclasses.dataclass
class Robustness:
    """Success against the level of one dynamics perturbation, for several policies on one plot."""

    run: tuple[str, ...] = ()
    """Run directories (repeat --run)."""
    param: str = "mass"
    """Perturbation: see `magic_mj.randomize.PARAMETERS`."""
    levels: str = "0,0.1,0.2,0.4"
    """Comma-separated levels (relative for mass/friction/..., control steps for latency)."""
    episodes: int = 200
    fidelity: Literal["planar", "wheeled"] | None = None
    """Evaluate on this fidelity instead of the run's (planar-to-wheeled transfer)."""
    out: str = "robustness.png"
    batch: int = 256


def cmd_robustness(a: Robustness) -> int:
    from magic_mj import robustness

    if not a.run:
        raise UsageError("give at least one --run")
    try:
        levels = [float(x) for x in a.levels.split(",") if x.strip()]
    except ValueError as e:
        raise UsageError(f"--levels must be comma-separated numbers, got {a.levels!r}") from e
    result = robustness.sweep(list(a.run), a.param, levels, episodes=a.episodes, fidelity=a.fidelity, out=a.out, batch=a.batch)
    print(json.dumps(result, indent=2))
    return 0


# --- bench ---------------------------------------------------------------------------------------


@dataclasses.dataclass
class Bench:
    """Control steps/s of MJX (batched) and of C MuJoCo (one thread) on a scene."""

    scene: str = "soccer-3v2"
    fidelity: Literal["planar", "wheeled"] = "planar"
    batch: int = 1024
    steps: int = 100
    physics_only: bool = False
    """Time the physics alone instead of the full task step (rules, observations, defenders)."""
    json: bool = False


def cmd_bench(a: Bench) -> int:
    from magic_mj import bench

    result = bench.as_dict(bench.run(a.scene, a.fidelity, a.batch, a.steps, physics_only=a.physics_only))
    if a.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:32} {v}")
    return 0


COMMANDS = {
    "train": (Train, cmd_train),
    "eval": (Eval, cmd_eval),
    "render": (Render, cmd_render),
    "demo": (Demo, cmd_demo),
    "robustness": (Robustness, cmd_robustness),
    "bench": (Bench, cmd_bench),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from magic_mj.platform import pin_single_core_on_cpu_hosts

    pin_single_core_on_cpu_hosts()
    if argv and argv[0] in ("demo", "render"):
        # MuJoCo picks its GL backend at import: decide before anything imports it.
        from magic_mj.render import ensure_headless_gl

        ensure_headless_gl()
    args = tyro.extras.subcommand_cli_from_dict(
        {name: cls for name, (cls, _) in COMMANDS.items()},
        prog="magic-mj",
        description=__doc__.split("\n\n")[0],
        args=argv,
    )
    handler = next(fn for cls, fn in COMMANDS.values() if isinstance(args, cls))
    _setup_jax()
    from magic_mj.learn.checkpoint import CheckpointError

    try:
        return handler(args)
    except (UsageError, ValueError, FileNotFoundError, CheckpointError, OSError) as e:
        print(f"magic-mj {argv[0] if argv else ''}: error: {e}", file=sys.stderr)
        return 2

if __name__ == "__main__":
    sys.exit(main())
