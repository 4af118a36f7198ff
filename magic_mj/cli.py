"""`magic-mj`: train, evaluate, render, benchmark and demo from the command line.

    magic-mj demo                                   # render the shipped MAGIC soccer policy
    magic-mj train --task soccer-3v2 --algo magic --learner ppo --out runs/soccer
    magic-mj eval --run runs/soccer --episodes 200 --json
    magic-mj select-checkpoint --run runs/soccer --episodes 100   # best checkpoint -> runs/soccer/best
    magic-mj render --run runs/soccer --episodes 4 --out soccer.mp4
    magic-mj render --policy scripted --task pursuit-5 --out pursuit.mp4
    magic-mj robustness --run runs/a --run runs/b --param mass --levels 0,0.1,0.2,0.4
    magic-mj bench --scene soccer-3v2 --fidelity planar --batch 8192 --json

Every subcommand has --help. Errors in what the user asked for end the program with a one-line
message (exit status 2), not a traceback.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import sys
from typing import Literal

import tyro

from magic_mj.multitask_cli import TrainMultitask, ZeroShot, cmd_train_multitask, cmd_zeroshot
from magic_mj.robotarium.commands import (
    ExportRobotarium,
    RobotariumCheck,
    cmd_export_robotarium,
    cmd_robotarium_check,
)


class UsageError(Exception):
    """A problem with what the user asked for; printed as one line."""


def _json(obj, indent: int | None = None) -> str:
    """What a command prints as JSON: strict (NaN and infinities as null, never `NaN`)."""
    from magic_mj import fileio

    return fileio.dumps(obj, indent=indent, sort_keys=False)


def _setup_jax(cache: bool = True) -> None:
    """Settings for every command: a persistent compilation cache (MJX compiles take seconds),
    unless the caller (a test, a notebook) chose a cache directory already."""
    import jax

    if cache and not jax.config.jax_compilation_cache_dir:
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
    """Continue the run in --out as its recipe.json records it, from its newest intact checkpoint
    (flags given with --resume must agree with the recipe, except total_steps, checkpoint_every,
    keep_checkpoints, log_every, updates_per_chunk and num_devices)."""
    resume_step: int | None = None
    """With --resume: continue from this checkpoint update instead of the newest intact one (the
    newer ones are moved to superseded_checkpoints/)."""
    time_budget: float | None = None
    """Stop (after a checkpoint) once training has run this many seconds (a pipeline recipe: its
    whole wall time, compiles and checkpoint selection included)."""
    seeds: str | None = None
    """Pipeline recipes (a TOML with [[phase]] tables): seeds trained side by side in one process,
    comma-separated (e.g. 0,1,2); each gets RUN/seed<S>/."""
    lr_scales: str | None = None
    """Pipeline recipes: learning-rate factors searched side by side, comma-separated (e.g.
    0.5,1,2); every seed trains once per factor in the same program, in RUN/seed<S>-lr<x>/."""
    init_from: str | None = None
    """Fine-tuning: start the new run from this run's (or exported policy's, e.g.
    magic_mj/pretrained/soccer-3v2-magic) parameters instead of the seed's; the optimiser starts
    fresh. Recorded in recipe.json; the policy (method, preset, sizes) must be the same."""
    task_override: tuple[str, ...] = ()
    """Task config overrides, key=value (e.g. kind=discrete decision_every=3 robot_mass=0.3
    message_dropout=0.1); each value is checked against the config field's type."""
    policy_override: tuple[str, ...] = ()
    """Policy config overrides, key=value (e.g. hid_size=64)."""
    train_override: tuple[str, ...] = ()
    """Other TrainConfig fields, key=value (e.g. entropy_coef=0.01 checkpoint_every=50 ppo.epochs=2)."""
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
    from magic_mj import rundir, runs
    from magic_mj.learn import pipeline as pipeline_lib

    if pipeline_lib.is_pipeline_file(a.config):
        return _train_pipeline(a)
    if a.seeds is not None or a.lr_scales is not None:
        raise UsageError("--seeds and --lr-scales are for pipeline recipes (a --config with [[phase]] tables); "
                         "use --seed and --lr")  # fmt: skip

    if a.distributed or a.coordinator is not None:
        from magic_mj.learn import distributed

        distributed.initialize(a.coordinator, a.num_processes, a.process_id)
    train = {k: v for k, v in (("learner", a.learner), ("num_envs", a.num_envs), ("total_steps", a.total_steps),
                               ("rollout_len", a.rollout_len), ("seed", a.seed), ("lr", a.lr),
                               ("num_devices", a.num_devices)) if v is not None}  # fmt: skip
    train.update(rundir.parse_train_overrides(a.train_override))
    requested = rundir.requested_recipe(a.config, {
        "task": a.task, "method": a.algo, "train": train, "init_from": a.init_from,
        "task_overrides": rundir.parse_free_overrides(a.task_override, "task"),
        "policy_overrides": rundir.parse_free_overrides(a.policy_override, "policy"),
    })  # fmt: skip
    plan = rundir.plan_training(requested, a.out, resume=a.resume, resume_step=a.resume_step)
    init_params = runs.init_params(plan.experiment) if plan.resume_from is None else None
    _warn_if_long_on_cpu(plan.experiment.recipe.train, a.time_budget)
    from magic_mj.learn import distributed

    lock = distributed.is_writer()  # one lock per run directory: its writer's
    plan.commit(report=lambda line: print(f"magic-mj train: {line}", file=sys.stderr), lock=lock)
    try:
        summary = _run_training(plan, a.time_budget, a.progress, init_params)
    finally:
        if lock:
            rundir.release_lock(plan.out)
    last, won = summary.get("last", {}), summary.get("success", {})
    # success: the last logged window's (where episodes ended), and the best window so far
    print(_json({"out": str(plan.out), "updates": summary["updates"], "env_steps": summary["env_steps"],
                 "env_sps": summary["env_sps"], "success": won.get("last"), "success_best": won.get("best"),
                 "steps_taken": last.get("steps_taken"), "return": last.get("return"),
                 "stopped_by": summary.get("stopped_by")}))  # fmt: skip
    return 0


def _comma_list(text: str | None, kind: type, flag: str, what: str) -> list | None:
    """`--flag 0,1,2` as a list of `kind` (None when the flag is not given); UsageError otherwise."""
    if text is None:
        return None
    try:
        return [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{flag} takes comma-separated {what}, got {text!r}") from None


def _train_pipeline(a: Train) -> int:
    """`train --config PIPELINE.toml`: every phase in turn, the seeds side by side, then selection."""
    from magic_mj import rundir
    from magic_mj.learn import pipeline as pipeline_lib

    refused = [flag for flag, v in (("--task", a.task), ("--algo", a.algo), ("--learner", a.learner), ("--seed", a.seed),
                                    ("--init-from", a.init_from), ("--task-override", a.task_override),
                                    ("--policy-override", a.policy_override), ("--resume-step", a.resume_step))
               if v not in (None, ())]  # fmt: skip
    if refused:
        raise UsageError(
            f"{', '.join(refused)}: not for a pipeline recipe (set them in its [[phase]] tables)"
        )
    train = {k: v for k, v in (("num_envs", a.num_envs), ("total_steps", a.total_steps), ("rollout_len", a.rollout_len),
                               ("lr", a.lr)) if v is not None}  # fmt: skip
    train.update(rundir.parse_train_overrides(a.train_override))
    seeds = _comma_list(a.seeds, int, "--seeds", "integers")
    scales = _comma_list(a.lr_scales, float, "--lr-scales", "numbers")
    pipe = pipeline_lib.load(a.config).with_overrides(seeds=seeds, time_budget=a.time_budget, train=train,
                                                      lr_scales=scales)  # fmt: skip
    summary = pipeline_lib.run_pipeline(pipe, a.out, resume=a.resume, progress=a.progress,
                                        report=lambda line: print(f"magic-mj train: {line}", file=sys.stderr))  # fmt: skip
    sel = summary["selection"]
    print(_json({"out": a.out, "wall_s": summary["wall_s"], "device": summary["device"],
                      "phases": [{k: p[k] for k in ("name", "updates", "stopped_by", "ended_s", "train_success_last",
                                                    "train_success_best")} for p in summary["phases"]],
                      "selected": {s: {"candidate": v["selected"]["candidate"], "validation_success": v["selected"]["success"],
                                       "best": summary["best"][s]} for s, v in sel.items()}}))  # fmt: skip
    return 0


CPU_STEPS_WARNING = 50_000_000
"""Env steps past which `train` on a CPU says the run will take days (recipes sized for a GPU)."""


def _warn_if_long_on_cpu(cfg, time_budget: float | None) -> None:
    import jax

    if cfg.total_steps > CPU_STEPS_WARNING and time_budget is None and jax.default_backend() == "cpu":
        print(f"magic-mj train: note: {cfg.total_steps:,} env steps is a GPU-sized run; on a CPU it takes days "
              "(10M env steps of soccer-3v2 take ~4 h on one core): cut it with --total-steps or "
              "--time-budget SECONDS", file=sys.stderr)  # fmt: skip


def _run_training(plan, time_budget: float | None, progress: bool, init_params=None) -> dict:
    """Train the planned run; metrics.csv is fsynced with every checkpoint (and when stopping)."""
    from magic_mj import fileio
    from magic_mj.learn import train as train_lib

    exp = plan.experiment
    cfg = exp.recipe.train
    csv_path = plan.out / "metrics.csv"

    def sync_and_budget(update: int, row: dict) -> bool:
        stop = time_budget is not None and row["time_s"] >= time_budget
        if stop or update % cfg.checkpoint_every == 0 or update >= cfg.num_updates:
            fileio.fsync_path(csv_path)
        return stop

    return train_lib.run_training(cfg, exp.env, exp.policy, plan.out, resume=plan.resume, progress=progress,
                                  callbacks=[sync_and_budget], link_mask_fn=exp.link_mask_fn,
                                  init_params=init_params)  # fmt: skip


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
    """Episodes run in parallel (>= 1)."""
    json: bool = False
    """Print the full result as JSON."""
    out: str | None = None
    """Write results JSON (and marl-eval JSON beside it) here."""
    task_override: tuple[str, ...] = ()
    """Task config overrides for the evaluation, key=value (e.g. dr_mass=0.2 message_dropout=0.1)."""


def cmd_eval(a: Eval) -> int:
    from magic_mj import evaluate, rundir

    result = evaluate.evaluate_run(
        run=a.run, policy=a.policy, task=a.task, episodes=a.episodes, seeds=a.seeds, mode=a.mode,
        batch=a.batch, out=a.out, task_overrides=rundir.parse_free_overrides(a.task_override, "task"),
    )  # fmt: skip
    print(_json(result, indent=2) if a.json else evaluate.format_table(result))
    return 0


@dataclasses.dataclass
class SelectCheckpoint:
    """Evaluate every kept checkpoint of a run on validation episodes (seed 2000; eval uses 1000+)
    and export the best as a policy (default RUN/best), with selection.json/.csv/.png beside it."""

    run: str
    """Run directory (its checkpoints/; keep more with --train-override keep_checkpoints=N)."""
    episodes: int = 100
    """Validation episodes per checkpoint."""
    metric: Literal["success", "return", "steps_taken"] = "success"
    """Select by this (steps_taken: lower is better)."""
    mode: Literal["deterministic", "stochastic"] = "deterministic"
    min_feasible: float | None = None
    """Only checkpoints with at least this fraction of control steps passing the Robotarium checks."""
    stride: int = 1
    """Every stride-th checkpoint, counted back from the newest."""
    batch: int = 256
    out: str | None = None
    """Where the selected policy goes (default RUN/best)."""
    task_override: tuple[str, ...] = ()
    """Task config overrides for the validation episodes, key=value."""
    progress: bool = True


def cmd_select_checkpoint(a: SelectCheckpoint) -> int:
    from magic_mj import rundir, selection

    result = selection.select_checkpoint(
        a.run, episodes=a.episodes, metric=a.metric, mode=a.mode, min_feasible=a.min_feasible, stride=a.stride,
        batch=a.batch, out=a.out, task_overrides=rundir.parse_free_overrides(a.task_override, "task"),
        progress=a.progress,
    )  # fmt: skip
    best = result["selected"]
    print(_json({"out": result["out"], "update": int(best["update"]), "env_steps": best["env_steps"], a.metric: best[a.metric],
                      "feasible": best.get("feasible"), "checkpoints": len(result["checkpoints"])}))  # fmt: skip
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
    width: int | None = None
    """Pixels per episode tile (default 640 for one episode, 480 when several are tiled)."""
    height: int | None = None
    """Pixels per episode tile (default 480 for one episode, 360 when several are tiled)."""
    seed: int = 0
    deterministic: bool = False
    trails: bool = False
    fmt: Literal["mp4", "gif"] | None = None
    stride: int = 1
    """Render every stride-th control step (the video still plays in real time)."""
    task_override: tuple[str, ...] = ()
    """Task config overrides, key=value (e.g. max_steps=100 message_dropout=0.2)."""
    json: bool = False
    """Print what was written as JSON."""


def _print_written(info: dict, as_json: bool) -> None:
    print(
        _json(info) if as_json else f"wrote {info['out']} ({info['frames']} frames, {info['render_s']:.1f} s)"
    )


def cmd_render(a: Render) -> int:
    from magic_mj import rundir, video  # main() selected the headless GL backend before any mujoco import

    info = video.render_to_file(
        out=a.out, run=a.run, policy=a.policy, task=a.task, episodes=a.episodes, camera=a.camera,
        width=a.width, height=a.height, seed=a.seed, deterministic=a.deterministic, trails=a.trails, fmt=a.fmt,
        stride=a.stride, task_overrides=rundir.parse_free_overrides(a.task_override, "task"), details=True,
    )  # fmt: skip
    _print_written(info, a.json)
    return 0


@dataclasses.dataclass
class Demo:
    """Render a pretrained MAGIC soccer-3v2 policy shipped with magic_mj to an MP4."""

    out: str = "demo.mp4"
    policy: str = "soccer-3v2-magic-cbf"
    """A policy in magic_mj/pretrained: soccer-3v2-magic-cbf (trained with the Robotarium's barrier
    certificate in the env: every control step passes the Robotarium's checks) or soccer-3v2-magic
    (trained without it: it scores by contesting the ball and collides)."""
    episodes: int = 1
    camera: str = "top"
    seed: int = 0
    task_override: tuple[str, ...] = ()
    """Task config overrides, key=value (e.g. max_steps=100)."""
    json: bool = False
    """Print what was written as JSON."""


def cmd_demo(a: Demo) -> int:
    from magic_mj import rundir, runs, video  # main() selected the headless GL backend

    info = video.render_to_file(out=a.out, run=str(runs.pretrained_dir(a.policy)), policy="run", episodes=a.episodes,
                                camera=a.camera, seed=a.seed, details=True,
                                task_overrides=rundir.parse_free_overrides(a.task_override, "task"))  # fmt: skip
    _print_written(info, a.json)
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
    task_override: tuple[str, ...] = ()
    """Task config overrides applied at every level, key=value (e.g. max_steps=100)."""


def cmd_robustness(a: Robustness) -> int:
    from magic_mj import robustness, rundir

    if not a.run:
        raise UsageError("give at least one --run")
    try:
        levels = [float(x) for x in a.levels.split(",") if x.strip()]
    except ValueError as e:
        raise UsageError(f"--levels must be comma-separated numbers, got {a.levels!r}") from e
    result = robustness.sweep(list(a.run), a.param, levels, episodes=a.episodes, fidelity=a.fidelity, out=a.out,
                              batch=a.batch, task_overrides=rundir.parse_free_overrides(a.task_override, "task"))  # fmt: skip
    print(_json(result, indent=2))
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
    cpu_steps: int = 2000
    """Control steps of the C MuJoCo (one thread) comparison."""
    json: bool = False


def cmd_bench(a: Bench) -> int:
    from magic_mj import bench

    result = bench.as_dict(bench.run(a.scene, a.fidelity, a.batch, a.steps, physics_only=a.physics_only,
                                     cpu_steps=a.cpu_steps))  # fmt: skip
    if a.json:
        print(_json(result))
    else:
        for k, v in result.items():
            print(f"{k:32} {v}")
    return 0


COMMANDS = {
    # name: (arguments dataclass, handler(arguments) -> exit status); one row per subcommand.
    "train": (Train, cmd_train),
    "eval": (Eval, cmd_eval),
    "select-checkpoint": (SelectCheckpoint, cmd_select_checkpoint),
    "render": (Render, cmd_render),
    "demo": (Demo, cmd_demo),
    "robustness": (Robustness, cmd_robustness),
    "bench": (Bench, cmd_bench),
    "train-multitask": (TrainMultitask, cmd_train_multitask),
    "zeroshot": (ZeroShot, cmd_zeroshot),
    "export-robotarium": (ExportRobotarium, cmd_export_robotarium),
    "robotarium-check": (RobotariumCheck, cmd_robotarium_check),
}


def _parse(argv: list[str]):
    """tyro's parse of `argv`; a parse error ends the program with one line on stderr (exit 2)
    instead of tyro's boxed message (`--help` is printed as tyro formats it)."""
    import contextlib
    import io

    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf):
            return tyro.extras.subcommand_cli_from_dict(
                {name: cls for name, (cls, _) in COMMANDS.items()},
                prog="magic-mj",
                description=__doc__.split("\n\n")[0],
                args=argv,
            )
    except SystemExit as e:
        if not e.code:
            sys.stderr.write(buf.getvalue())
            raise
        command = argv[0] if argv and argv[0] in COMMANDS else ""
        print(f"magic-mj{' ' + command if command else ''}: error: {_one_line_parse_error(buf.getvalue())}",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(2) from None


def _one_line_parse_error(text: str) -> str:
    """tyro's boxed error as one line: the message, a "perhaps you meant" flag or the list of
    subcommands where tyro gives one (not the box, the help pointers, nor the `None` that stands
    for "not given" in an optional flag's choices)."""
    import re

    sections: list[list[str]] = [[]]
    boxed = False  # rich draws a box on a terminal that takes it; plain text has a title line
    for raw in text.splitlines():
        inner = raw.strip()
        if inner.startswith(("╭", "╰")):
            boxed = True
            continue
        line = inner.strip("│").strip()
        if re.fullmatch(r"[─-]{3,}", line):
            sections.append([])
        elif line:
            sections[-1].append(line)
    if not boxed and len(sections) > 1:
        sections = sections[1:]  # the title
    message = " ".join(sections[0]) or " ".join(text.split()) or "could not parse the command line"
    m = re.match(
        r"Error parsing (\S+): no type matching (\S+) could be instantiated from \[(.*?)\]\.", message
    )
    if m:
        kinds = [k for k in m.group(2).split("|") if k != "{None}"]
        message = f"{m.group(1)}: expected {' or '.join(kinds).lower()}, got {m.group(3)}"
    message = re.sub(r"'None', |, 'None'", "", message).replace(" Got errors:", "")
    for sec in sections[1:]:
        joined = " ".join(sec)
        if joined.startswith("Perhaps you meant"):
            flags = [f for f in dict.fromkeys(re.findall(r"(?<![\w-])--[\w-]+", joined)) if f != "--help"]
            message += f"; perhaps you meant {', '.join(flags)}" if flags else ""
        elif joined.startswith("Available subcommands"):
            message += f"; {joined[0].lower()}{joined[1:]}"
    return message


def _quiet_closed_loop(hook):
    """A sys.unraisablehook that drops asyncio's "Event loop is closed" RuntimeError: what the
    tensorstore reads still in flight raise from their threads when orbax gives up on a damaged
    checkpoint and closes their event loop (the damage itself is reported in one line). Anything
    else goes to `hook`."""

    def quiet(unraisable):
        value = unraisable.exc_value
        if isinstance(value, RuntimeError) and str(value) == "Event loop is closed":
            return
        hook(unraisable)

    quiet.magic_mj_quiet = True
    return quiet


def _empty_override_flag(argv: list[str]) -> str | None:
    """The first `--*-override` flag given with no key=value after it (the parser would take it as
    "no overrides" and start a default run), else None."""
    for i, tok in enumerate(argv):
        flag = tok.split("=", 1)[0]
        if flag.startswith("--") and flag.endswith("-override") and "=" not in tok:
            nxt = argv[i + 1] if i + 1 < len(argv) else None
            if nxt is None or nxt.startswith("--"):
                return flag
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not getattr(sys.unraisablehook, "magic_mj_quiet", False):
        sys.unraisablehook = _quiet_closed_loop(sys.unraisablehook)
    from magic_mj.platform import pin_single_core_on_cpu_hosts

    pin_single_core_on_cpu_hosts()
    if argv and argv[0] in ("demo", "render"):
        # MuJoCo picks its GL backend at import: decide before anything imports it.
        from magic_mj.render import ensure_headless_gl

        ensure_headless_gl()
    empty = _empty_override_flag(argv)
    if empty:
        print(f"magic-mj {argv[0]}: error: {empty} needs at least one key=value after it; nothing was run",
              file=sys.stderr)  # fmt: skip
        return 2
    args = _parse(argv)
    handler = next(fn for cls, fn in COMMANDS.values() if isinstance(args, cls))
    _setup_jax()
    from magic_mj.fileio import OutputDirError
    from magic_mj.learn.checkpoint import CheckpointError

    try:
        return handler(args)
    except (UsageError, ValueError, FileNotFoundError, CheckpointError, OutputDirError, OSError) as e:
        message = " ".join(str(e).split())  # one line, whatever the exception's layout
        print(f"magic-mj {argv[0] if argv else ''}: error: {message}", file=sys.stderr)
        return 2
    except Exception as e:
        from magic_mj.learn.driver import NonFiniteError

        if not isinstance(e, NonFiniteError):
            raise
        print(f"magic-mj {argv[0]}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 1  # the run failed (not the command line): exit 1


if __name__ == "__main__":
    sys.exit(main())
