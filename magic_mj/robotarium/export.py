"""`magic-mj export-robotarium`: a trained run as a self-contained Robotarium experiment.

    export_robotarium("runs/soccer", "robotarium/soccer")      # -> the folder below

The folder holds what the Robotarium needs and nothing of magic_mj, JAX or MuJoCo:

| file | what |
|---|---|
| main.py | the experiment, written as the Robotarium's examples are (`template/main.py`) |
| numpy_policy.py | the policy's forward pass in numpy (`numpy_policy.py`) |
| world.py | the task's rules, observations, scripted robots, virtual ball / prey (`world.py`) |
| barrier.py | the barrier-certificate safety filter (`barrier.py`), used when the config enables it |
| weights.npz | the policy's parameters, flat `"<module>/<param>"` float32 arrays |
| config.json | task constants, the policy config, the Robotarium profile, seed, mode, barrier |
| policy/ | the run's recipe and parameters (magic_mj's own format), for `magic-mj robotarium-check` |
| README.md | how to run and submit it |

Tasks: `soccer-NvM` and `pursuit-N` / `pursuit-evade-N`; methods: every one of
`magic_mj.policies.METHODS`. A task needing more robots than the Robotarium holds (20), another
task family, an unknown method or a run without parameters is refused with a one-line `ExportError`.
"""

from __future__ import annotations

import dataclasses
import io
import json
import pathlib
import re
import shutil

import numpy as np

from magic_mj.robotarium import safety

MAX_ROBOTS = 20
"""Robots the real Robotarium testbed can run at once (its guide, shared/research/robots.md A.1)."""
SUPPORTED_METHODS = ("magic", "nocomm", "commnet", "ic3net", "tarmac", "gacomm")
TEMPLATE_FILES = ("main.py", "numpy_policy.py", "world.py", "barrier.py")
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
        raise ExportError(f"method {recipe.method!r} cannot be exported; supported methods: {', '.join(SUPPORTED_METHODS)}")
    need = robots_needed(recipe.task)
    if need is None:
        raise ExportError(f"task {recipe.task!r} has no robots to put on the Robotarium; export soccer-NvM or pursuit-N runs")
    if need > MAX_ROBOTS:
        raise ExportError(f"task {recipe.task!r} needs {need} robots; the Robotarium runs at most {MAX_ROBOTS}")
    has_ckpt = (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").iterdir())
    if not (run_dir / "params.msgpack").is_file() and not has_ckpt:
        raise ExportError(f"run {str(run_dir)!r} has no checkpoint yet (no params.msgpack, no checkpoints/): train it first")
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
        if not ((m.geom_contype[g] & m.geom_conaffinity[ball]) or (m.geom_contype[ball] & m.geom_conaffinity[g])):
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
    barrier: bool = False,
    deterministic: bool = True,
    seed: int = 0,
    profile: str | None = None,
) -> pathlib.Path:
    """Write the Robotarium experiment of `run` (a run directory or exported policy) into `out`.

    barrier: run the barrier certificate in the experiment; deterministic: greedy actions (else
    sampled); seed: the episode's start (numpy RNG); profile: the Robotarium release whose
    constants convert wheel speeds to (v, w) (default `feasibility.DEFAULT_PROFILE`).
    """
    from flax import serialization

    from magic_mj import runs
    from magic_mj.learn import checkpoint as ckpt_lib
    from magic_mj.robotarium import numpy_policy

    run_dir = pathlib.Path(run)
    recipe = _check_recipe(run_dir)
    try:
        loaded = runs.load_run(run_dir, step)
    except (FileNotFoundError, ckpt_lib.CheckpointError) as e:
        raise ExportError(f"run {str(run_dir)!r}: cannot read its parameters ({e})") from e
    ra = profile_constants(profile)
    bcfg = dataclasses.replace(safety.default_config(), boundary=tuple(ra["boundary"]))
    config = {
        "format": 1,
        "task": task_config(loaded.env),
        "action": action_config(loaded.env),
        "policy": policy_config(recipe, loaded.policy, loaded.env),
        "robotarium": ra,
        "run": {"seed": int(seed), "deterministic": bool(deterministic),
                "barrier": {"enabled": bool(barrier), "config": bcfg.to_dict()}},  # fmt: skip
        "source": {"run": str(run_dir), "task": recipe.task, "method": recipe.method},
    }
    dest = ckpt_lib.ensure_writable_dir(out)
    weights = numpy_policy.flatten_params(loaded.params)
    buf = io.BytesIO()
    np.savez(buf, **weights)
    ckpt_lib.atomic_write_bytes(dest / "weights.npz", buf.getvalue())
    ckpt_lib.atomic_write_text(dest / "config.json", json.dumps(config, indent=2))
    here = pathlib.Path(__file__).parent
    for name in TEMPLATE_FILES:
        src = here / "template" / name if name == "main.py" else here / name
        ckpt_lib.atomic_write_text(dest / name, src.read_text())
    policy_dir = ckpt_lib.ensure_writable_dir(dest / "policy")
    runs.write_recipe(policy_dir, loaded.recipe)
    ckpt_lib.atomic_write_bytes(policy_dir / "params.msgpack", serialization.to_bytes(loaded.params))
    ckpt_lib.atomic_write_text(dest / "README.md", _readme(config))
    shutil.rmtree(dest / "__pycache__", ignore_errors=True)
    return dest


def _readme(config: dict) -> str:
    t, p = config["task"], config["policy"]
    n = t["n_robots"]
    return f"""# {t['name']} ({p['method']}) on the Robotarium

Exported by `magic-mj export-robotarium` from `{config['source']['run']}`.

- Robots: {n} (create the experiment with {n} robots); {len([a for a in t['agent_robot'] if a >= 0])} driven by the policy.
- Duration: at most {t['max_steps'] * t['decision_every']} iterations of 0.033 s ({t['max_steps'] * t['decision_every'] * 0.033:.1f} s).
- Files to upload: main.py (the main file), numpy_policy.py, world.py, barrier.py, config.json, weights.npz.
- Needs: numpy, matplotlib and the Robotarium simulator (`rps`); nothing else.
- Run locally: `pip install robotarium-python-simulator==0.0.0 cvxopt scipy matplotlib numpy`, then `python main.py`.
- Settings in config.json, "run": seed, deterministic (greedy actions), barrier.enabled (the
  Robotarium's unicycle barrier certificate on every robot's command).
- Check against magic_mj's own evaluation: `magic-mj robotarium-check --export <this folder> --episodes 100`.
"""
