"""`magic-mj robotarium-check`: an exported experiment in the Robotarium simulator V2, side by side
with magic_mj's own evaluation of the same policy from the same starts.

    summary = robotarium_check("robotarium/soccer", episodes=100)

The simulator is the Robotarium's Python simulator V2 (`rps`, its repository
github.com/robotarium/robotarium_python_simulator; `docs/robotarium.md` says how to install it), run
headless (matplotlib's Agg backend, `show_figure=False`, `sim_in_real_time=False`) with the
initialization phase on, as the testbed's verifier runs it: each episode builds a fresh
`Robotarium` through the exported `main.run_episode`, which drives the robots from the chargers to
the start first. An episode whose initialization has not finished after `INIT_LIMIT` iterations
(V2 sets no limit) is stopped and counted as not started. Its error counts are the simulator's own
`_validate` counts (robots_outside_boundaries: iterations with a robot outside the arena;
robots_too_close: pairs of offset centres too close per iteration; exceeded_actuator_limits:
iterations with a wheel over the limit).

magic_mj's side is the run the export was made from (its recipe and parameters; `--run` for
another), with the export's barrier setting and start-spacing rule: (1) from the very starts the
simulator's episodes had (the poses the initialization reached, the ball placed there), one MJX
episode each (`run_magic_mj_from`); (2) its own draws of the start distribution
(`magic_mj.acting.run_episodes`, what `magic-mj eval` runs, seeds as given). Its boundary and
collision counts are its MJX trajectories' under the simulator's profile
(`trajectory_robotarium_counts`), its wheel-limit count the env's own. `replay_counts` feeds one
trajectory to both checkers.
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

KEYS = (("robots_outside_boundaries", "boundary", "boundary"), ("robots_too_close", "collision", "collision"),
        ("exceeded_actuator_limits", "actuator", "wheel_limit"))  # fmt: skip
"""(simulator V2 error key, short name, magic_mj feasibility key)."""
SIMULATOR_PROFILE = "v2.0.0-github"
"""The `magic_mj.feasibility` profile of the simulator this check runs (V2.0.0, b23069e)."""
INIT_LIMIT = 3000
"""Iterations (99 s) after which an unfinished initialization counts as an episode not started."""
V2_INSTALL = "install the Robotarium simulator V2: git clone https://github.com/robotarium/robotarium_python_simulator && pip install ./robotarium_python_simulator"


class CheckError(ValueError):
    """The check cannot run (no export there, simulator missing); one line."""


class InitTimeout(RuntimeError):
    """The simulator's initialization did not reach the start within INIT_LIMIT iterations."""


def _require_simulator():
    try:
        import rps.robotarium as robotarium
    except ImportError as e:
        raise CheckError(f"the Robotarium simulator is not installed ({e}); {V2_INSTALL}") from e
    if not hasattr(robotarium.Robotarium, "debug"):
        raise CheckError(
            f"the Robotarium simulator at {robotarium.__file__} is not V2 (no Robotarium.debug); {V2_INSTALL}"
        )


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


@contextlib.contextmanager
def init_limit(limit: int | None = None):
    """Within: a `Robotarium` whose initialization runs past `limit` iterations (default
    INIT_LIMIT) raises InitTimeout."""
    import rps.robotarium as robotarium

    limit = INIT_LIMIT if limit is None else limit
    original = robotarium.Robotarium.step

    def step(self):
        if getattr(self, "initializing", False) and self._iteration >= limit:
            raise InitTimeout(f"the initialization did not reach the start in {limit} iterations")
        return original(self)

    robotarium.Robotarium.step = step
    try:
        yield
    finally:
        robotarium.Robotarium.step = original


def load_experiment(export_dir: str | pathlib.Path):
    """Import an exported folder's main.py as a module (its siblings on sys.path)."""
    from magic_mj.robotarium import export

    path = pathlib.Path(export_dir)
    if not (path / "main.py").is_file() or not (path / export.CONFIG_MODULE).is_file():
        raise CheckError(
            f"{str(path)!r} is not an exported Robotarium experiment (no main.py / {export.CONFIG_MODULE})"
        )
    _require_simulator()
    for sibling in ("barrier", "numpy_policy", "world", "experiment_config"):
        sys.modules.pop(sibling, None)  # another export's copies may be imported already
    spec = importlib.util.spec_from_file_location(
        f"robotarium_experiment_{abs(hash(str(path.resolve())))}", path / "main.py"
    )
    module = importlib.util.module_from_spec(spec)
    with _headless():
        spec.loader.exec_module(module)
    return module


def run_simulator(export_dir, episodes: int, *, seed: int = 0, barrier: bool | str | None = None,
                  deterministic: bool | None = None, record: bool = False, initialize: bool = True,
                  progress=None) -> list[dict[str, Any]]:  # fmt: skip
    """`episodes` episodes of the exported experiment in the Robotarium simulator (seeds seed,
    seed + 1, ...); each episode's metrics, simulator error counts, "started" (the initialization
    finished), and `replay`: its recorded trajectory through both checkers (`replay_counts`);
    `record` keeps the poses and commands. progress: called with each episode's result."""
    main = load_experiment(export_dir)
    out = []
    with _headless(), init_limit(), open(os.devnull, "w") as null:
        for e in range(episodes):
            try:
                with contextlib.redirect_stdout(null):  # the initialization and debug() print per episode
                    res = main.run_episode(seed=seed + e, show_figure=False, sim_in_real_time=False, use_barrier=barrier,
                                           deterministic=deterministic, record=True, initialize=initialize)  # fmt: skip
            except InitTimeout:
                res = {"seed": seed + e, "started": False, "init_iterations": INIT_LIMIT}
                out.append(res)
                if progress is not None:
                    progress(res)
                continue
            res["started"] = True
            res["replay"] = replay_counts(res["poses"][: len(res["commands"])], res["commands"])
            res["clean_iterations"] = res["replay"]["clean_iterations"]
            if not record:
                res.pop("poses"), res.pop("commands")
            out.append(res)
            if progress is not None:
                progress(res)
    return out


def source_run(export_dir, run: str | pathlib.Path | None = None) -> tuple[pathlib.Path, int | None, dict]:
    """(run directory, checkpoint step, task overrides) of magic_mj's side of an export."""
    from magic_mj.robotarium import export

    config = export.load_config(export_dir)
    src = config.get("source", {})
    path = pathlib.Path(run if run is not None else src.get("run", ""))
    if not (path / "recipe.json").is_file():
        raise CheckError(
            f"magic_mj's run {str(path)!r} of this export is not there; pass --run DIR (the run it was exported from)"
        )
    return path, (None if run is not None else src.get("step")), dict(src.get("task_overrides", {}))


def _load(export_dir, barrier: bool, run=None):
    from magic_mj import runs

    path, step, overrides = source_run(export_dir, run)
    overrides["safety_filter"] = "cbf" if barrier else "none"
    return runs.load_run(path, step, **overrides)


def run_magic_mj(
    export_dir, episodes: int, *, barrier: bool, deterministic: bool, seed: int = 0, batch: int = 50, run=None
):
    """magic_mj's evaluation of the exported policy from its own draws of the start distribution
    (`acting.run_episodes`, seed `seed`): metrics [episodes] per name, with the boundary and
    collision counts of its trajectories under the simulator's profile (`SIMULATOR_PROFILE`) as
    "sim/boundary" and "sim/collision" (`trajectory_robotarium_counts`)."""
    from magic_mj import acting

    loaded = _load(export_dir, barrier, run)
    actor = acting.policy_actor(
        loaded.policy,
        loaded.params,
        loaded.env,
        deterministic=deterministic,
        bound=acting.recipe_bound(loaded.recipe),
    )  # the bound it was trained with
    res = acting.run_episodes(loaded.env, actor, episodes, batch=min(batch, episodes), seed=seed, record=True)
    metrics = dict(res.metrics)
    metrics.update(trajectory_robotarium_counts(loaded.env, res.qpos, res.metrics["control_steps"]))
    return metrics


def run_magic_mj_from(export_dir, starts: np.ndarray, balls: np.ndarray | None, *, barrier: bool, deterministic: bool,
                      seed: int = 0, batch: int = 50, run=None, episode_seeds=None):  # fmt: skip
    """magic_mj's episodes of the exported policy from given starts: robot poses [E, n, 3] and the
    ball's (x, y) [E, 2] (soccer; None otherwise), one MJX episode each (`env.place`); metrics
    [E] per name as `run_magic_mj`. episode_seeds [E] (ints): each episode's JAX key is
    `episode_key(seed, its seed)`, so an episode's random draws (the MAGIC Scheduler's graphs,
    sampled even when greedy) do not depend on the batch it runs in or on the episodes beside it;
    None: one key per wave of `batch` episodes (as before issue 35's gap study)."""
    import jax
    import jax.numpy as jnp

    from magic_mj import acting

    loaded = _load(export_dir, barrier, run)
    env = loaded.env
    actor = acting.policy_actor(
        loaded.policy,
        loaded.params,
        env,
        deterministic=deterministic,
        bound=acting.recipe_bound(loaded.recipe),
    )
    starts = np.asarray(starts, np.float32)
    n_ep = starts.shape[0]
    batch = min(batch, n_ep)
    waves = math.ceil(n_ep / batch)
    pad = waves * batch - n_ep
    starts = np.concatenate([starts, np.repeat(starts[-1:], pad, 0)]) if pad else starts
    if balls is not None:
        balls = np.asarray(balls, np.float32)
        balls = np.concatenate([balls, np.repeat(balls[-1:], pad, 0)]) if pad else balls

    def body(c, k):
        states, carry, finished, steps = c
        action, carry, _ = actor.act(carry, states, k)
        new, qpos = jax.vmap(env.step_with_trace)(states, action)
        live = ~finished
        new = acting.tree_where(finished, states, new)
        qpos = jnp.where(live[:, None, None], qpos, new.physics.qpos[:, None])
        return (new, carry, finished | new.done, steps + live), qpos

    @jax.jit
    def wave(key, poses, ball):
        k_reset, k_run = jax.random.split(key)
        keys = jax.random.split(k_reset, batch)
        states = (
            jax.vmap(env.place)(keys, poses, ball) if ball is not None else jax.vmap(env.place)(keys, poses)
        )
        init = (states, actor.init(batch), jnp.zeros(batch, bool), jnp.zeros(batch))
        (states, _, _, _), qpos = jax.lax.scan(body, init, jax.random.split(k_run, env.max_steps))
        return states.metrics, jnp.swapaxes(qpos, 0, 1)

    def one(key, poses, ball):  # one episode from its own key: a batch of 1
        k_reset, k_run = jax.random.split(key)
        states = env.place(k_reset, poses, ball) if ball is not None else env.place(k_reset, poses)
        states = jax.tree.map(lambda a: a[None], states)
        init = (states, actor.init(1), jnp.zeros(1, bool), jnp.zeros(1))
        (states, _, _, _), qpos = jax.lax.scan(body, init, jax.random.split(k_run, env.max_steps))
        return jax.tree.map(lambda a: a[0], states.metrics), qpos[:, 0]

    @jax.jit
    def wave_own(keys, poses, ball):
        if ball is None:
            metrics, qpos = jax.vmap(lambda k, p: one(k, p, None))(keys, poses)
        else:
            metrics, qpos = jax.vmap(one)(keys, poses, ball)
        return metrics, qpos

    parts = []
    if episode_seeds is not None:
        own = np.asarray(episode_seeds, np.int64)
        own = np.concatenate([own, np.repeat(own[-1:], pad)]) if pad else own
        for w in range(waves):
            sl = slice(w * batch, (w + 1) * batch)
            keys = jnp.stack([episode_key(seed, int(e)) for e in own[sl]])
            parts.append(jax.device_get(wave_own(keys, starts[sl], None if balls is None else balls[sl])))
    else:
        keys = jax.random.split(jax.random.key(seed), waves)
        for w in range(waves):
            sl = slice(w * batch, (w + 1) * batch)
            parts.append(jax.device_get(wave(keys[w], starts[sl], None if balls is None else balls[sl])))
    metrics = {k: np.concatenate([p[0][k] for p in parts])[:n_ep] for k in parts[0][0]}
    qpos = np.concatenate([p[1] for p in parts])[:n_ep]
    qpos = qpos.reshape(n_ep, -1, qpos.shape[-1])
    metrics.update(trajectory_robotarium_counts(env, qpos, metrics["control_steps"]))
    return metrics


def episode_key(seed: int, episode_seed: int):
    """The JAX key of the MJX episode of `episode_seed` in a check of base `seed`."""
    import jax

    return jax.random.fold_in(jax.random.key(seed), episode_seed)


def trajectory_robotarium_counts(
    env, qpos: np.ndarray, control_steps: np.ndarray, profile: str = SIMULATOR_PROFILE
):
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
    return {
        "mean": float(v.mean()),
        "se": se,
        "total": float(v.sum()),
        "episodes_with": float(np.mean(v > 0)),
    }


def compare(sim: list[dict], mj: dict[str, np.ndarray]) -> dict[str, Any]:
    """Side-by-side statistics per episode of the started simulator episodes and magic_mj's (from
    the same starts): success, decisions, and each error count (magic_mj's boundary and collision
    under the simulator's profile, its wheel-limit count on the commanded, pre-clip wheels: the
    exported experiment clips them before `set_velocities`, so the simulator can only see an
    over-limit command where its own (v, w) threshold lets one through)."""
    rows = {"success": {"robotarium": _stats([r["success"] for r in sim]), "magic_mj": _stats(mj["success"])},
            "steps_taken": {"robotarium": _stats([r["decisions"] for r in sim]), "magic_mj": _stats(mj["steps_taken"])}}  # fmt: skip
    for sim_key, short, mj_key in KEYS:
        mine = mj[f"sim/{short}"] if f"sim/{short}" in mj else mj[f"feas/{mj_key}_count"]
        rows[f"{short}_errors"] = {
            "robotarium": _stats([r["errors"][sim_key] for r in sim]),
            "magic_mj": _stats(mine),
        }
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


def paired(sim: list[dict], mj: dict[str, np.ndarray]) -> dict[str, Any]:
    """Episode by episode from the same start: how often the two agree on success, and the
    mean difference simulator - magic_mj with its standard error."""
    a = np.array([r["success"] for r in sim], np.float64)
    b = np.asarray(mj["success"], np.float64)
    d = a - b
    se = float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else 0.0
    return {"episodes": int(d.size), "both": int(np.sum((a > 0) & (b > 0))), "neither": int(np.sum((a == 0) & (b == 0))),
            "robotarium_only": int(np.sum((a > 0) & (b == 0))), "magic_mj_only": int(np.sum((a == 0) & (b > 0))),
            "difference": float(d.mean()), "difference_se": se}  # fmt: skip


def robotarium_check(export: str | pathlib.Path, episodes: int = 100, *, barrier: bool | None = None,
                     deterministic: bool | None = None, seed: int = 0, out: str | None = None, run=None,
                     own_draws: bool = True, progress=None) -> dict[str, Any]:  # fmt: skip
    """Run both and return {"export", "task", "method", "episodes", "started", "barrier",
    "deterministic", "rows": {metric: {"robotarium": stats, "magic_mj": stats}} (magic_mj from the
    same starts), "paired", "magic_mj_own_draws" (success of its own draws of the starts, seeds
    `seed`...), "init_iterations", "same_trajectories"}; write it as JSON to `out`."""
    from magic_mj.robotarium import export as export_lib

    if episodes < 1:
        raise CheckError(f"episodes must be >= 1, got {episodes}")
    path = pathlib.Path(export)
    if not (path / export_lib.CONFIG_MODULE).is_file():
        raise CheckError(
            f"{str(path)!r} is not an exported Robotarium experiment (no {export_lib.CONFIG_MODULE})"
        )
    config = export_lib.load_config(path)
    source_run(path, run)  # fail early, before the simulator's episodes, if magic_mj's run is not there
    barrier = config["run"]["barrier"]["enabled"] if barrier is None else barrier
    deterministic = config["run"]["deterministic"] if deterministic is None else deterministic
    every = run_simulator(
        path, episodes, seed=seed, barrier=barrier, deterministic=deterministic, progress=progress
    )
    sim = [r for r in every if r["started"]]
    summary = {
        "export": str(path), "task": config["task"]["name"], "method": config["policy"]["method"],
        "profile": config["robotarium"]["profile"], "simulator_profile": SIMULATOR_PROFILE, "episodes": episodes,
        "started": len(sim), "not_started_seeds": [r["seed"] for r in every if not r["started"]],
        "barrier": bool(barrier), "deterministic": bool(deterministic),
        "start_spacing": config["task"].get("soccer", {}).get("start_spacing"),
        "init_iterations": _stats([r["init_iterations"] for r in sim]) if sim else None,
    }  # fmt: skip
    if sim:
        summary["init_iterations"]["max"] = float(max(r["init_iterations"] for r in sim))
        same = same_trajectory_counts([res.pop("replay") for res in sim])
        starts = np.array([r["start"] for r in sim])
        balls = np.array([r["ball_start"] for r in sim]) if sim[0].get("ball_start") is not None else None
        mj = run_magic_mj_from(path, starts, balls, barrier=bool(barrier), deterministic=deterministic, seed=seed, run=run,
                               episode_seeds=[r["seed"] for r in sim])  # fmt: skip
        summary.update(rows=compare(sim, mj), paired=paired(sim, mj), same_trajectories=same)
        summary["per_episode"] = [{"seed": r["seed"], "robotarium": float(r["success"]), "magic_mj": float(m),
                                   "init_iterations": r["init_iterations"], **{k: r["errors"][k] for k, _, _ in KEYS}}
                                  for r, m in zip(sim, mj["success"], strict=True)]  # fmt: skip
    if own_draws:
        own = run_magic_mj(
            path, episodes, barrier=bool(barrier), deterministic=deterministic, seed=seed, run=run
        )
        summary["magic_mj_own_draws"] = {"success": _stats(own["success"]),
                                         **{f"{k}_errors": _stats(own[f"sim/{k}"]) for k in ("boundary", "collision")}}  # fmt: skip
    if out is not None:
        from magic_mj.learn import checkpoint as ckpt_lib

        ckpt_lib.atomic_write_text(out, json.dumps(summary, indent=2))
    return summary


def same_trajectory_counts(per: list[dict[str, Any]]) -> dict[str, Any]:
    """Episodes' `replay_counts` (the simulator's recorded trajectories through both checkers)
    summed: per check the totals of each side and in how many episodes the two counts are equal;
    `equal_episodes` counts the episodes in which all three are."""
    out: dict[str, Any] = {
        "episodes": len(per),
        "equal_episodes": sum(p["robotarium"] == p["magic_mj"] for p in per),
    }
    for _, key, _ in KEYS:
        out[key] = {
            "robotarium": sum(p["robotarium"][key] for p in per),
            "magic_mj": sum(p["magic_mj"][key] for p in per),
            "equal_episodes": sum(p["robotarium"][key] == p["magic_mj"][key] for p in per),
        }
    return out


def format_table(summary: dict[str, Any]) -> str:
    lines = [
        f"{summary['task']} ({summary['method']}), {summary['episodes']} episodes in the Robotarium simulator V2 "
        f"({summary['started']} started), barrier {'on' if summary['barrier'] else 'off'}, "
        f"{'greedy' if summary['deterministic'] else 'sampled'} actions, simulator profile {SIMULATOR_PROFILE}, "
        f"commands thresholded for {summary['profile']}",  # fmt: skip
        f"  {'per episode':18} {'Robotarium simulator':>24} {'magic_mj, same starts':>24}",
    ]
    for name, row in summary.get("rows", {}).items():
        a, b = row["robotarium"], row["magic_mj"]
        lines.append(
            f"  {name:18} {a['mean']:>14.3f} +- {a['se']:<7.3f} {b['mean']:>14.3f} +- {b['se']:<7.3f}"
        )
    if summary.get("init_iterations"):
        i = summary["init_iterations"]
        lines.append(f"  initialization: {i['mean']:.0f} iterations on average, at most {i['max']:.0f}")
    if summary.get("paired"):
        p = summary["paired"]
        lines.append(f"  same starts: success in both {p['both']}, neither {p['neither']}, simulator only {p['robotarium_only']}, "
                     f"magic_mj only {p['magic_mj_only']}; difference {p['difference']:+.3f} +- {p['difference_se']:.3f}")  # fmt: skip
    if summary.get("magic_mj_own_draws"):
        o = summary["magic_mj_own_draws"]["success"]
        lines.append(f"  magic_mj from its own draws of the starts: success {o['mean']:.3f} +- {o['se']:.3f}")
    same = summary.get("same_trajectories")
    if same:
        totals = ", ".join(f"{k} {same[k]['robotarium']} / {same[k]['magic_mj']}" for _, k, _ in KEYS)
        lines.append(f"  the simulator's own trajectories through both checkers: counts equal in "
                     f"{same['equal_episodes']} of {same['episodes']} episodes (totals simulator / magic_mj: {totals})")  # fmt: skip
    return "\n".join(lines)


# --- one trajectory through both checkers ---------------------------------------------------------


def replay_counts(poses: np.ndarray, commands: np.ndarray) -> dict[str, dict[str, int]]:
    """poses [T, n, 3] and Robotarium commands [T, n, 2] (v, w) of T iterations through the
    simulator's own `_validate` (on the commands `set_velocities` holds, before the threshold `step`
    applies, as `step` does) and through magic_mj's `feasibility.trajectory_counts` with the
    simulator's profile (`SIMULATOR_PROFILE`), on the same poses and commands. -> {"robotarium":
    counts, "magic_mj": counts}, each with keys boundary, collision, actuator, and
    "clean_iterations": the iterations in which the simulator finds neither a boundary nor a
    collision error (the errors that reject an experiment; the actuator one only warns)."""
    _require_simulator()
    import rps.robotarium as robotarium

    poses = np.asarray(poses, np.float64)
    commands = np.asarray(commands, np.float64)
    t_len, n = poses.shape[:2]
    with _headless(), open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        r = robotarium.Robotarium(number_of_robots=n, show_figure=False, sim_in_real_time=False,
                                  initial_conditions=poses[0].T.copy(), skip_initialization=True)  # fmt: skip
    errors: dict[str, Any] = {}
    checked = np.zeros_like(commands)
    clean = 0

    def rejecting():
        return errors.get("robots_outside_boundaries", 0), errors.get("robots_too_close", 0)

    for t in range(t_len):
        r._poses = poses[t].T.copy()
        r.set_velocities(np.arange(n), commands[t].T.copy())
        checked[t] = np.asarray(r._velocities).T
        before = rejecting()
        errors = r._validate(
            errors
        )  # only ever adds to the counts, so an unchanged pair is a clean iteration
        clean += rejecting() == before
    sim = {short: int(errors.get(key, 0)) for key, short, _ in KEYS}
    return {"robotarium": sim, "magic_mj": magic_mj_counts(poses, checked), "clean_iterations": clean}


def magic_mj_counts(
    poses: np.ndarray, commands: np.ndarray, profile: str = SIMULATOR_PROFILE
) -> dict[str, int]:
    """magic_mj's Robotarium counts of poses [T, n, 3] and unicycle commands [T, n, 2] (v, w) under
    `profile`'s constants and conventions (`feasibility.trajectory_counts`), computed in float64 as
    the simulator does."""
    import jax

    from magic_mj import feasibility

    prof = feasibility.get_profile(profile)
    v, w = commands[..., 0], commands[..., 1]
    length, r = prof.base_length, prof.wheel_radius
    wheels = np.stack([(2 * v - length * w) / (2 * r), (2 * v + length * w) / (2 * r)], axis=-1)
    poses = np.asarray(poses, np.float64)
    if prof.boundary_count == "iteration" and prof.collision_count == "pair" and poses.shape[0]:
        # Sums over iterations: pad to a power of two with iterations no check fires on (robots
        # still, far apart, inside the arena), so that a few shapes compile, not one per length.
        t_len, n = poses.shape[:2]
        pad = max(64, 1 << (t_len - 1).bit_length()) - t_len
        cols = math.ceil(math.sqrt(n))
        grid = np.array([[-1.2 + 2.4 * (i % cols) / max(cols - 1, 1), -0.75 + 1.5 * (i // cols) / max(cols - 1, 1), 0.0]
                         for i in range(n)])  # fmt: skip
        poses = np.concatenate([poses, np.broadcast_to(grid, (pad, n, 3))])
        wheels = np.concatenate([wheels, np.zeros((pad, n, 2))])
    with jax.enable_x64(True):
        counts = feasibility.trajectory_counts(poses, wheels, profile=prof)
        return {short: int(round(float(counts[mj_key]))) for _, short, mj_key in KEYS}
