"""`magic-mj robotarium-check`: an exported experiment in the official Robotarium simulator, side by
side with magic_mj's own evaluation of the same policy.

    summary = robotarium_check("robotarium/soccer", episodes=100)

The simulator is the packaged `robotarium-python-simulator` (the optional dependency group
`robotarium`: `pip install -e ".[robotarium]"`), run headless (matplotlib's Agg backend,
`show_figure=False`). Each episode builds a fresh `Robotarium` object through the exported
`main.run_episode`; its error counts are the simulator's own `_validate` counts (boundary: robots
outside the arena per iteration; collision: pairs too close per iteration; actuator: iterations with
a wheel over the limit). The packaged simulator keeps ONE error dict for the whole process
(`_validate(self, errors={})`, a mutable default), so the check empties it before every episode.

magic_mj's side is `magic_mj.acting.run_episodes` (what `magic-mj eval` runs) on the exported run
(`policy/`), with the barrier filter on when the experiment's is: its boundary and collision counts
are its MJX trajectories' under the simulator's profile (`trajectory_robotarium_counts`), its
wheel-limit count the env's own. `replay_counts` feeds one trajectory to both checkers.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import os
import pathlib
import sys
from typing import Any

import numpy as np

KEYS = (("boundary", "boundary"), ("collision", "collision"), ("actuator", "wheel_limit"))
"""(simulator error key, magic_mj feasibility key)."""
SIMULATOR_PROFILE = "pypi-0.0.0"
"""The `magic_mj.feasibility` profile of the packaged simulator this check runs."""


class CheckError(ValueError):
    """The check cannot run (no export there, simulator missing); one line."""


def _require_simulator():
    try:
        import rps.robotarium  # noqa: F401
    except ImportError as e:
        raise CheckError(
            f"the Robotarium simulator is not installed ({e}); install the optional group: pip install -e \".[robotarium]\""
        ) from e


@contextlib.contextmanager
def _headless():
    import matplotlib

    previous = matplotlib.get_backend()
    matplotlib.use("Agg", force=True)
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            matplotlib.use(previous, force=True)


def load_experiment(export_dir: str | pathlib.Path):
    """Import an exported folder's main.py as a module (its siblings on sys.path)."""
    path = pathlib.Path(export_dir)
    if not (path / "main.py").is_file() or not (path / "config.json").is_file():
        raise CheckError(f"{str(path)!r} is not an exported Robotarium experiment (no main.py / config.json)")
    _require_simulator()
    for sibling in ("barrier", "numpy_policy", "world"):
        sys.modules.pop(sibling, None)  # another export's copies may be imported already
    spec = importlib.util.spec_from_file_location(f"robotarium_experiment_{abs(hash(str(path.resolve())))}", path / "main.py")
    module = importlib.util.module_from_spec(spec)
    with _headless():
        spec.loader.exec_module(module)
    return module


def clear_simulator_errors() -> None:
    """Empty the packaged simulator's process-wide error dict (see the module docstring)."""
    from rps.robotarium_abc import RobotariumABC

    defaults = RobotariumABC._validate.__defaults__
    if defaults and isinstance(defaults[0], dict):
        defaults[0].clear()


def run_simulator(export_dir, episodes: int, *, seed: int = 0, barrier: bool | None = None,
                  deterministic: bool | None = None, record: bool = False) -> list[dict[str, Any]]:  # fmt: skip
    """`episodes` episodes of the exported experiment in the Robotarium simulator (seeds seed,
    seed + 1, ...); each episode's metrics, simulator error counts, and `replay`: its recorded
    trajectory through both checkers (`replay_counts`); `record` keeps the poses and commands."""
    main = load_experiment(export_dir)
    out = []
    with _headless(), open(os.devnull, "w") as null:
        for e in range(episodes):
            clear_simulator_errors()
            with contextlib.redirect_stdout(null):  # call_at_scripts_end prints a report per episode
                res = main.run_episode(seed=seed + e, show_figure=False, sim_in_real_time=False,
                                       use_barrier=barrier, deterministic=deterministic, record=True)  # fmt: skip
            res["replay"] = replay_counts(res["poses"][: len(res["commands"])], res["commands"])
            res["clean_iterations"] = res["replay"]["clean_iterations"]
            if not record:
                res.pop("poses"), res.pop("commands")
            out.append(res)
    return out


def run_magic_mj(export_dir, episodes: int, *, barrier: bool, deterministic: bool, seed: int = 0, batch: int = 50):
    """magic_mj's evaluation of the exported policy: metrics [episodes] per name, with the
    boundary and collision counts of its trajectories under the simulator's profile
    (`SIMULATOR_PROFILE`) as "sim/boundary" and "sim/collision" (`trajectory_robotarium_counts`)."""
    from magic_mj import acting, runs

    overrides = {"safety_filter": "cbf"} if barrier else {}
    loaded = runs.load_run(pathlib.Path(export_dir) / "policy", **overrides)
    actor = acting.policy_actor(loaded.policy, loaded.params, loaded.env, deterministic=deterministic,
                                 bound=acting.recipe_bound(loaded.recipe))  # the bound it was trained with
    res = acting.run_episodes(loaded.env, actor, episodes, batch=min(batch, episodes), seed=seed, record=True)
    metrics = dict(res.metrics)
    metrics.update(trajectory_robotarium_counts(loaded.env, res.qpos, res.metrics["control_steps"]))
    return metrics


def trajectory_robotarium_counts(env, qpos: np.ndarray, control_steps: np.ndarray, profile: str = SIMULATOR_PROFILE):
    """Boundary and collision counts [episodes] of recorded MJX episodes under `profile`'s checks
    and conventions (which sum per iteration: 'robot', 'pair', 'iteration').

    qpos: [episodes, T, nq] after each control step (frozen after the end); control_steps:
    [episodes] live control steps. The Robotarium checks the poses before each step: the episode's
    start, then qpos[:, :steps - 1]. Starts never violate a check (spawns keep robots >= 0.16 m apart
    and inside the arena), so the counts over qpos[:, :steps - 1] are the episode's. "sim/clean":
    control steps with neither a boundary nor a collision error.
    """
    import jax
    import jax.numpy as jnp

    from magic_mj import feasibility

    prof = feasibility.get_profile(profile)
    n = env.n_robots

    def one(q):
        poses = env.physics.robot_poses(_QposOnly(q))
        c = feasibility.step_counts(poses, jnp.zeros((n, 2)), profile=prof)
        return c["boundary"], c["collision"]

    boundary, collision = (np.asarray(v) for v in jax.jit(jax.vmap(jax.vmap(one)))(jnp.asarray(qpos)))
    steps = np.asarray(control_steps)
    live = np.arange(qpos.shape[1])[None, :] < (steps[:, None] - 1)
    dirty = np.sum(((boundary > 0) | (collision > 0)) & live, axis=1)
    return {"sim/boundary": np.sum(boundary * live, axis=1), "sim/collision": np.sum(collision * live, axis=1),
            "sim/clean": steps - dirty}  # fmt: skip


class _QposOnly:
    """What `Physics.robot_poses` reads of a state."""

    def __init__(self, qpos):
        self.qpos = qpos


def _stats(values) -> dict[str, float]:
    v = np.asarray(values, np.float64)
    se = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "se": se, "total": float(v.sum()), "episodes_with": float(np.mean(v > 0))}


def compare(sim: list[dict], mj: dict[str, np.ndarray]) -> dict[str, Any]:
    """Side-by-side statistics per episode: success, decisions, and each error count (magic_mj's
    boundary and collision under the simulator's profile, its wheel-limit count on the commanded,
    pre-clip wheels: the exported experiment clips them before `set_velocities`, so the simulator
    can only see an over-limit command where its own (v, w) threshold lets one through)."""
    rows = {"success": {"robotarium": _stats([r["success"] for r in sim]), "magic_mj": _stats(mj["success"])},
            "steps_taken": {"robotarium": _stats([r["decisions"] for r in sim]), "magic_mj": _stats(mj["steps_taken"])}}  # fmt: skip
    for sim_key, mj_key in KEYS:
        mine = mj[f"sim/{sim_key}"] if f"sim/{sim_key}" in mj else mj[f"feas/{mj_key}_count"]
        rows[f"{sim_key}_errors"] = {"robotarium": _stats([r["errors"][sim_key] for r in sim]), "magic_mj": _stats(mine)}
    for extra in ("n_arrived", "ball_touched"):  # the task's own progress measure, where it has one
        if extra in mj and extra in sim[0]:
            rows[extra] = {"robotarium": _stats([r[extra] for r in sim]), "magic_mj": _stats(mj[extra])}
    iters = [r["iterations"] for r in sim]
    rows["control_steps"] = {"robotarium": _stats(iters), "magic_mj": _stats(mj["control_steps"])}
    if "sim/clean" in mj:  # share of steps with neither a boundary nor a collision error
        rows["feasible_step_share"] = {
            "robotarium": _stats([r["clean_iterations"] / max(r["iterations"], 1) for r in sim]),
            "magic_mj": _stats(mj["sim/clean"] / np.maximum(mj["control_steps"], 1)),
        }
    return rows


def robotarium_check(export: str | pathlib.Path, episodes: int = 100, *, barrier: bool | None = None,
                     deterministic: bool | None = None, seed: int = 0, out: str | None = None) -> dict[str, Any]:  # fmt: skip
    """Run both and return {"export", "task", "method", "episodes", "barrier", "deterministic",
    "rows": {metric: {"robotarium": stats, "magic_mj": stats}}}; write it as JSON to `out`."""
    if episodes < 1:
        raise CheckError(f"episodes must be >= 1, got {episodes}")
    path = pathlib.Path(export)
    if not (path / "config.json").is_file():
        raise CheckError(f"{str(path)!r} is not an exported Robotarium experiment (no config.json)")
    config = json.loads((path / "config.json").read_text())
    barrier = config["run"]["barrier"]["enabled"] if barrier is None else barrier
    deterministic = config["run"]["deterministic"] if deterministic is None else deterministic
    sim = run_simulator(path, episodes, seed=seed, barrier=barrier, deterministic=deterministic)
    same = same_trajectory_counts([res.pop("replay") for res in sim])
    mj = run_magic_mj(path, episodes, barrier=barrier, deterministic=deterministic, seed=seed)
    summary = {
        "export": str(path), "task": config["task"]["name"], "method": config["policy"]["method"],
        "profile": config["robotarium"]["profile"], "simulator_profile": SIMULATOR_PROFILE, "episodes": episodes, "barrier": bool(barrier),
        "deterministic": bool(deterministic), "rows": compare(sim, mj), "same_trajectories": same,
    }  # fmt: skip
    if out is not None:
        from magic_mj.learn import checkpoint as ckpt_lib

        ckpt_lib.atomic_write_text(out, json.dumps(summary, indent=2))
    return summary


def same_trajectory_counts(per: list[dict[str, Any]]) -> dict[str, Any]:
    """Episodes' `replay_counts` (the simulator's recorded trajectories through both checkers)
    summed: per check the totals of each side and in how many episodes the two counts are equal;
    `equal_episodes` counts the episodes in which all three are."""
    out: dict[str, Any] = {"episodes": len(per), "equal_episodes": sum(p["robotarium"] == p["magic_mj"] for p in per)}
    for key, _ in KEYS:
        out[key] = {
            "robotarium": sum(p["robotarium"][key] for p in per),
            "magic_mj": sum(p["magic_mj"][key] for p in per),
            "equal_episodes": sum(p["robotarium"][key] == p["magic_mj"][key] for p in per),
        }
    return out


def format_table(summary: dict[str, Any]) -> str:
    lines = [f"{summary['task']} ({summary['method']}), {summary['episodes']} episodes, "
             f"barrier {'on' if summary['barrier'] else 'off'}, {'greedy' if summary['deterministic'] else 'sampled'} actions, "
             f"simulator profile {SIMULATOR_PROFILE}, commands thresholded for {summary['profile']}",  # fmt: skip
             f"  {'per episode':18} {'Robotarium simulator':>24} {'magic_mj (MJX)':>24}"]
    for name, row in summary["rows"].items():
        a, b = row["robotarium"], row["magic_mj"]
        lines.append(f"  {name:18} {a['mean']:>14.3f} +- {a['se']:<7.3f} {b['mean']:>14.3f} +- {b['se']:<7.3f}")
    same = summary.get("same_trajectories")
    if same:
        totals = ", ".join(f"{k} {same[k]['robotarium']} / {same[k]['magic_mj']}" for k, _ in KEYS)
        lines.append(f"  the simulator's own trajectories through both checkers: counts equal in "
                     f"{same['equal_episodes']} of {same['episodes']} episodes (totals simulator / magic_mj: {totals})")  # fmt: skip
    return "\n".join(lines)


# --- one trajectory through both checkers ---------------------------------------------------------


def replay_counts(poses: np.ndarray, commands: np.ndarray) -> dict[str, dict[str, int]]:
    """poses [T, n, 3] and Robotarium commands [T, n, 2] (v, w) of T iterations through the
    simulator's own `_validate` (after its `set_velocities` thresholding) and through magic_mj's
    `feasibility.trajectory_counts` with the simulator's profile (`SIMULATOR_PROFILE`), on the same
    poses and thresholded commands. -> {"robotarium": counts, "magic_mj": counts}, each with keys
    boundary, collision, actuator, and "clean_iterations": the iterations in which the simulator
    finds neither a boundary nor a collision error (the errors that reject an experiment; the
    actuator one only reports a threshold)."""
    _require_simulator()
    import rps.robotarium as robotarium

    poses = np.asarray(poses, np.float64)
    commands = np.asarray(commands, np.float64)
    t_len, n = poses.shape[:2]
    with _headless():
        r = robotarium.Robotarium(number_of_robots=n, show_figure=False, initial_conditions=poses[0].T.copy())
    errors: dict[str, Any] = {}
    checked = np.zeros_like(commands)
    clean = 0

    def rejecting():
        return errors.get("boundary", 0), errors.get("collision", 0)

    for t in range(t_len):
        r.poses = poses[t].T.copy()
        r.set_velocities(np.arange(n), commands[t].T.copy())
        checked[t] = np.asarray(r.velocities).T
        before = rejecting()
        r._validate(errors)  # only ever adds to the counts, so an unchanged pair is a clean iteration
        clean += rejecting() == before
    sim = {k: int(errors.get(k, 0)) for k, _ in KEYS}
    return {"robotarium": sim, "magic_mj": magic_mj_counts(poses, checked), "clean_iterations": clean}


def magic_mj_counts(poses: np.ndarray, commands: np.ndarray, profile: str = SIMULATOR_PROFILE) -> dict[str, int]:
    """magic_mj's Robotarium counts of poses [T, n, 3] and unicycle commands [T, n, 2] (v, w) under
    `profile`'s constants and conventions (`feasibility.trajectory_counts`), computed in float64 as
    the simulator does."""
    import jax

    from magic_mj import feasibility

    prof = feasibility.get_profile(profile)
    v, w = commands[..., 0], commands[..., 1]
    length, r = prof.base_length, prof.wheel_radius
    wheels = np.stack([(2 * v - length * w) / (2 * r), (2 * v + length * w) / (2 * r)], axis=-1)
    with jax.enable_x64(True):
        counts = feasibility.trajectory_counts(np.asarray(poses, np.float64), wheels, profile=prof)
        return {sim_key: int(round(float(counts[mj_key]))) for sim_key, mj_key in KEYS}
