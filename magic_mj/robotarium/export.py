"""`magic-mj export-robotarium`: a trained run as a self-contained Robotarium experiment.

    export_robotarium("runs/soccer", "robotarium/soccer")      # -> the folder below

The folder holds exactly the files to upload to the Robotarium, flat and of the types the testbed
accepts (`UPLOAD_TYPES`), and nothing of magic_mj, JAX or MuJoCo:

| file | what |
|---|---|
| main.py | the experiment, written as the Robotarium's V2 examples are (`template/main.py`) |
| numpy_policy.py | the policy's forward pass in numpy (`numpy_policy.py`) |
| world.py | the task's rules, observations, scripted robots, virtual ball / prey (`world.py`) |
| barrier.py | the barrier-certificate safety filter the policy was trained with (`barrier.py`) |
| experiment_config.py | generated: `CONFIG`, task constants, the policy config, the Robotarium profile, the weights' layout, seed, mode, barrier, the run it came from |
| weights.npy | the policy's parameters, one flat float32 array (`CONFIG["weights"]`: name, shape, offset) |

How to run and upload it is printed (`instructions`), not written. `magic-mj robotarium-check`
reads magic_mj's side (recipe, parameters) from the run the export names (`CONFIG["source"]`).

Tasks: `soccer-NvM` and `pursuit-N` / `pursuit-evade-N`; methods: every one of
`magic_mj.policies.METHODS`. A task needing more robots than the Robotarium holds (20), another
task family, an unknown method or a run without parameters is refused with a one-line `ExportError`.
"""

from __future__ import annotations

import dataclasses
import pathlib
import pprint
import re
import shutil

import numpy as np

from magic_mj.robotarium import safety

MAX_ROBOTS = 20
"""Robots the real Robotarium testbed can run at once (its guide, shared/research/robots.md A.1)."""
SUPPORTED_METHODS = ("magic", "nocomm", "commnet", "ic3net", "tarmac", "gacomm")
TEMPLATE_FILES = ("main.py", "numpy_policy.py", "world.py", "barrier.py")
CONFIG_MODULE = "experiment_config.py"
WEIGHTS_FILE = "weights.npy"
EXPORT_FILES = (*TEMPLATE_FILES, CONFIG_MODULE, WEIGHTS_FILE)
"""Every file an export writes (and all it writes)."""
UPLOAD_TYPES = (".py", ".npy", ".mat", ".m", ".mexa64", ".jpg", ".jpeg", ".png", ".gif", ".tiff", ".bmp")
"""File types the Robotarium testbed accepts, in a flat folder (shared/robotarium-v2/ORIGIN.md)."""
EXPORT_START_SPACING = 0.4
"""m, the soccer export's start-spacing rule (`SoccerConfig.start_spacing`) when the run has none:
every start V2's initialization reaches (docs/results/robotarium.md: 400 of 400 seeds)."""
BALL_ROBOT_RESTITUTION = 0.0
"""Normal restitution of ball-hull contacts in the virtual ball. Measured in C MuJoCo on the soccer
scene (a robot at 0.2 m/s meets a resting ball: it leaves at 0.21 m/s and is then pushed at the
robot's speed; `docs/robotarium.md`)."""
BALL_WALL_RESTITUTION = 0.14
"""Normal restitution of ball-wall contacts, measured in C MuJoCo (0.465 m/s in, 0.065 m/s out)."""
BALL_SUBSTEPS = 3
"""Ball steps per 0.033 s control step (the planar scene's physics substeps)."""


class ExportError(ValueError):
    """What the user asked for cannot be exported; the message is one line."""


def robots_needed(task: str) -> int | None:
    """Robots a robot task of this name puts in the arena (None: not a robot task name)."""
    m = re.fullmatch(r"soccer-(\d+)v(\d+)", task)
    if m:
        return int(m[1]) + int(m[2])
    m = re.fullmatch(r"pursuit-(evade-)?(\d+)", task)
    if m:
        return int(m[2]) + (1 if m[1] else 0)
    return None


def profile_constants(name: str | None = None) -> dict:
    """The constants of a Robotarium release (`magic_mj.feasibility` profiles; None: the default,
    the release the testbed checks by): its wheel radius, base length and wheel limit, which the
    experiment thresholds its (v, w) commands by, and its boundary, the barrier's."""
    from magic_mj import feasibility

    prof = feasibility.get_profile(name)
    return {
        "profile": prof.name,
        "wheel_radius": float(prof.wheel_radius),
        "base_length": float(prof.base_length),
        "max_wheel_speed": float(prof.max_wheel_speed),
        "boundary": [float(x) for x in prof.boundary],
    }


def _check_recipe(run_dir: pathlib.Path):
    from magic_mj import runs

    if not (run_dir / "recipe.json").is_file():
        raise ExportError(f"{str(run_dir)!r} is not a magic_mj run: it has no recipe.json")
    recipe = runs.load_recipe(run_dir / "recipe.json")
    if recipe.method not in SUPPORTED_METHODS:
        raise ExportError(
            f"method {recipe.method!r} cannot be exported; supported methods: {', '.join(SUPPORTED_METHODS)}"
        )
    need = robots_needed(recipe.task)
    if need is None:
        raise ExportError(
            f"task {recipe.task!r} has no robots to put on the Robotarium; export soccer-NvM or pursuit-N runs"
        )
    if need > MAX_ROBOTS:
        raise ExportError(
            f"task {recipe.task!r} needs {need} robots; the Robotarium runs at most {MAX_ROBOTS}"
        )
    has_ckpt = (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir())
    if not (run_dir / "params.msgpack").is_file() and not has_ckpt:
        raise ExportError(
            f"run {str(run_dir)!r} has no checkpoint yet (no params.msgpack, no checkpoints/): train it first"
        )
    return recipe


def ball_walls(scene) -> list[list[float]]:
    """[x0, y0, x1, y1, radius] of every capsule the ball collides with in `scene`'s model."""
    import mujoco

    m = scene.model
    ball = scene.ball_geom
    walls = []
    for g in range(m.ngeom):
        if g == ball or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            continue
        if not (
            (m.geom_contype[g] & m.geom_conaffinity[ball]) or (m.geom_contype[ball] & m.geom_conaffinity[g])
        ):
            continue
        if m.geom_bodyid[g] != 0:  # only static walls (world body)
            continue
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.geom_quat[g])
        axis = rot.reshape(3, 3)[:, 2]
        half = m.geom_size[g, 1]
        p0, p1 = m.geom_pos[g] - half * axis, m.geom_pos[g] + half * axis
        walls.append([float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1]), float(m.geom_size[g, 0])])
    return walls


def task_config(env) -> dict:
    """The constants world.py needs, read from the built env (its config, scene and robot)."""
    from magic_mj import robot
    from magic_mj.tasks.pursuit import Pursuit
    from magic_mj.tasks.soccer import Soccer

    c = env.cfg
    out = {
        "name": env.name,
        "n_robots": int(env.n_robots),
        "agent_robot": [int(x) for x in env.agent_robot],
        "obs_size": int(env.obs_size),
        "max_steps": int(env.max_steps),
        "decision_every": int(env.decision_every),
        "robot": {
            "wheel_radius": robot.WHEEL_RADIUS, "axle_length": robot.AXLE_LENGTH, "max_wheel_speed": robot.MAX_WHEEL_SPEED,
            "max_linear_speed": robot.MAX_LINEAR_SPEED, "max_turn_rate": robot.MAX_TURN_RATE,
            "diameter": robot.ROBOT_DIAMETER, "control_dt": robot.CONTROL_DT, "arena_bounds": list(robot.ARENA_BOUNDS),
            "motor": motor_config(env),
        },
    }  # fmt: skip
    if isinstance(env, Soccer):
        keys = ("n_attackers", "n_defenders", "max_attackers", "max_defenders", "field_half_length", "goal_width",
                "defender_speed", "defender_delay", "possession_time", "touch_margin", "stuck_time", "stuck_speed",
                "vision_radius", "attacker_x", "attacker_y", "defender_x", "defender_y", "keeper_y")  # fmt: skip
        p = c.params
        out["family"] = "soccer"
        out["soccer"] = {k: _plain(getattr(c, k)) for k in keys}
        out["soccer"]["advance"] = float(getattr(c, "advance", 0.0))
        out["soccer"]["start_spacing"] = float(getattr(c, "start_spacing", 0.0))
        out["ball"] = {
            "radius": p.ball_radius, "mass": p.ball_mass, "damping": p.ball_damping, "substeps": BALL_SUBSTEPS,
            "robot_restitution": BALL_ROBOT_RESTITUTION, "wall_restitution": BALL_WALL_RESTITUTION,
            "walls": ball_walls(env.scene),
        }  # fmt: skip
    elif isinstance(env, Pursuit):
        from magic_mj.tasks import pursuit

        out["family"] = "pursuit"
        out["pursuit"] = {
            "n_predators": c.n_predators, "n_rows": c.n_rows, "vision_radius": c.vision_radius,
            "capture_radius": env.capture_radius, "evade": c.evade, "prey_speed": c.prey_speed,
            "prey_vision": c.prey_vision, "spawn_grid": list(pursuit.SPAWN_GRID), "spawn_jitter": pursuit.SPAWN_JITTER,
        }  # fmt: skip
    else:
        raise ExportError(f"task {env.name!r} is not a soccer or pursuit task")
    return out


def motor_config(env) -> dict:
    """The planar MJX robot's wheel response as `world.motor_step` takes it (`world.MOTOR_FIELDS`):
    mass [kg], yaw inertia [kg m^2], motor gain [N/(m/s)] and traction limit [N] per wheel, physics
    substeps per control step. None for a scene of another fidelity than "planar" (the wheeled
    robot's tyres are another model)."""
    if env.cfg.fidelity != "planar":
        return None
    p = env.cfg.params
    return {"mass": float(p.robot_mass), "inertia_z": float(p.inertia_z()), "gain": float(p.motor_gain),
            "force_limit": float(p.force_limit()), "substeps": int(env.scene.config.n_substeps)}  # fmt: skip


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def policy_config(recipe, policy, env) -> dict:
    spec = env.action_spec
    bound = getattr(recipe.train, "action_bound", "tanh") if recipe.train is not None else "tanh"
    action = {"kind": spec.kind, "n_actions": spec.n_actions, "n_heads": spec.n_heads, "dim": spec.dim,
              "low": spec.low, "high": spec.high, "bound": bound}  # fmt: skip
    return {"method": recipe.method, "config": dataclasses.asdict(policy.config), "action": action}


def action_config(env) -> dict:
    a = env.cfg.action
    out = {"kind": a.kind, "decision_every": a.decision_every, "command_limit": a.command_limit}
    if a.kind == "discrete":
        out["table"] = a.primitive_table().astype(float).tolist()
        out["primitives"] = list(a.primitives)
    return out


def export_robotarium(
    run: str | pathlib.Path,
    out: str | pathlib.Path,
    *,
    step: int | None = None,
    barrier: bool | None = None,
    deterministic: bool = True,
    seed: int = 0,
    profile: str | None = None,
    start_spacing: float | None = None,
    motor_model: bool = True,
) -> pathlib.Path:
    """Write the Robotarium experiment of `run` (a run directory or exported policy) into `out`:
    exactly `EXPORT_FILES` (a file of another name already there is left alone).

    barrier: run the barrier certificate in the experiment (None: as the policy was trained, the
    run's `safety_filter="cbf"`), with the training env's certificate settings; deterministic:
    greedy actions (else sampled); seed: the episode's (every RNG of the run); profile: the
    Robotarium release whose constants convert wheel speeds to (v, w) (default
    `feasibility.DEFAULT_PROFILE`); start_spacing: soccer's start-spacing rule in m (None: the
    run's, or `EXPORT_START_SPACING` where it has none; 0: off); motor_model: the commands the
    experiment sends are the speeds magic_mj's planar robot reaches under the clipped wheel
    commands (`world.motor_step`: its motors' lag, about 31 ms forward and 17 ms in yaw), and its
    observed velocities the modelled ones, so that V2's kinematic unicycles move as the MJX robots
    the policy was trained on (off: the clipped command itself, as before issue 35's gap study).
    """
    from magic_mj import runs
    from magic_mj.learn import checkpoint as ckpt_lib
    from magic_mj.robotarium import numpy_policy

    run_dir = pathlib.Path(run)
    recipe = _check_recipe(run_dir)
    if start_spacing is not None and not 0 <= start_spacing <= 0.5:
        raise ExportError(f"start spacing must be in [0, 0.5] m, got {start_spacing}")
    try:
        loaded = runs.load_run(run_dir, step)
    except (FileNotFoundError, ckpt_lib.CheckpointError) as e:
        raise ExportError(f"run {str(run_dir)!r}: cannot read its parameters ({e})") from e
    env_cfg = loaded.env.cfg
    trained_barrier = env_cfg.safety_filter == "cbf"
    barrier = trained_barrier if barrier is None else bool(barrier)
    ra = profile_constants(profile)
    bcfg = safety.barrier_config(env_cfg.barrier)
    task = task_config(loaded.env)
    overrides = {}
    if task["family"] == "soccer":
        spacing = (
            start_spacing
            if start_spacing is not None
            else (task["soccer"]["start_spacing"] or EXPORT_START_SPACING)
        )
        task["soccer"]["start_spacing"] = float(spacing)
        overrides["start_spacing"] = float(spacing)
    weights = numpy_policy.flatten_params(loaded.params)
    layout, offset = [], 0
    for name, arr in weights.items():
        layout.append([name, list(arr.shape), offset])
        offset += int(arr.size)
    flat = np.concatenate([a.reshape(-1) for a in weights.values()]).astype(np.float32)
    config = {
        "format": 2,
        "task": task,
        "action": action_config(loaded.env),
        "policy": policy_config(recipe, loaded.policy, loaded.env),
        "robotarium": ra,
        "weights": layout,
        "run": {
            "seed": int(seed),
            "deterministic": bool(deterministic),
            "motor_model": bool(motor_model),
            "barrier": {
                "enabled": bool(barrier),
                "trained_with": bool(trained_barrier),
                "config": bcfg.to_dict(),
            },
        },  # fmt: skip
        "source": {
            "run": str(run_dir.resolve()),
            "step": step,
            "task": recipe.task,
            "method": recipe.method,
            "task_overrides": overrides,
        },  # fmt: skip
    }
    dest = ckpt_lib.ensure_writable_dir(out)
    for name in (
        "weights.npz",
        "config.json",
        "README.md",
    ):  # what format 1 exports wrote, refused by the testbed
        (dest / name).unlink(missing_ok=True)
    shutil.rmtree(dest / "policy", ignore_errors=True)
    buf = _npy_bytes(flat)
    ckpt_lib.atomic_write_bytes(dest / WEIGHTS_FILE, buf)
    ckpt_lib.atomic_write_text(dest / CONFIG_MODULE, config_module(config))
    here = pathlib.Path(__file__).parent
    for name in TEMPLATE_FILES:
        src = here / "template" / name if name == "main.py" else here / name
        ckpt_lib.atomic_write_text(dest / name, src.read_text())
    shutil.rmtree(dest / "__pycache__", ignore_errors=True)
    return dest


def _npy_bytes(arr: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def config_module(config: dict) -> str:
    """The generated experiment_config.py: `CONFIG`, a Python literal of `config`."""
    src = config["source"]
    return (
        f'"""The exported experiment\'s settings (generated by `magic-mj export-robotarium` from {src["run"]}).\n\n'
        'main.py reads CONFIG; edit "run" to change the seed, greedy or sampled actions, or the barrier."""\n\n'
        f"CONFIG = {pprint.pformat(config, width=110, sort_dicts=False)}\n"
    )


def load_config(export_dir: str | pathlib.Path) -> dict:
    """CONFIG of an exported folder, read without importing anything else of it."""
    import ast

    path = pathlib.Path(export_dir) / CONFIG_MODULE
    tree = ast.parse(path.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "CONFIG" for t in node.targets):
            return ast.literal_eval(node.value)
    raise ValueError(f"{str(path)!r} has no CONFIG")


def instructions(dest: pathlib.Path, config: dict) -> str:
    """How to run and upload the export (printed by the command; the testbed takes no README)."""
    t, p = config["task"], config["policy"]
    n = t["n_robots"]
    iters = t["max_steps"] * t["decision_every"]
    files = " ".join(EXPORT_FILES)
    return f"""{t["name"]} ({p["method"]}) exported to {dest} for the Robotarium (simulator API V2).
- Upload: {files} (flat; main.py is the main file), {n} robots.
- Duration: at most {iters} iterations of 0.033 s ({iters * 0.033:.1f} s) after the initialization.
- Run locally: install the Robotarium simulator V2 from its repository (git clone
  https://github.com/robotarium/robotarium_python_simulator && pip install ./robotarium_python_simulator),
  then `python main.py` in {dest} (`--fast`, `--no-figure`, `--seed N`, `--max-iterations N`).
- Settings: experiment_config.py, CONFIG["run"]: seed, deterministic, barrier.enabled ({"on" if config["run"]["barrier"]["enabled"] else "off"}), motor_model ({"on" if config["run"].get("motor_model") else "off"}).
- Check against magic_mj's own evaluation: magic-mj robotarium-check --export {dest} --episodes 100"""
