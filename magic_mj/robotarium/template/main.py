"""A magic_mj policy as a Robotarium experiment (written by `magic-mj export-robotarium`).

Upload every file of this folder to the Robotarium and choose main.py as the main file; run it
locally with the Robotarium Python simulator installed (`pip install robotarium-python-simulator
cvxopt scipy matplotlib numpy`): `python main.py`. It imports numpy, matplotlib, the simulator
(`rps`) and its sibling files only.

Each iteration of the loop below is one 0.033 s Robotarium step, as in the Robotarium's examples:
get_poses, compute the commands, set_velocities, step; call_at_scripts_end at the end. Every
`decision_every` steps the policy (numpy_policy.py, the trained network's forward pass) reads the
task's observations (world.py: rules, observations, scripted robots, and the virtual ball or prey,
drawn on the figure) and chooses wheel speeds for its robots; the scripted robots get theirs from
the task; the optional barrier certificate (barrier.py) filters all of them; each wheel is clipped
to the limit as magic_mj's robots are, and the result goes out as unicycle commands (v, w).
"""

import json
import os
import sys

import numpy as np
import rps.robotarium as robotarium

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

import barrier  # noqa: E402
import numpy_policy  # noqa: E402
import world as world_lib  # noqa: E402

with open(os.path.join(HERE, "config.json")) as f:
    CONFIG = json.load(f)
with np.load(os.path.join(HERE, "weights.npz")) as w:
    WEIGHTS = {k: w[k] for k in w.files}


def make_policy():
    p = CONFIG["policy"]
    return numpy_policy.NumpyPolicy(p["method"], p["config"], p["action"], WEIGHTS)


def wheels_of(action):
    """The policy's action -> commanded wheel speeds [n_agents, 2] rad/s (before clipping)."""
    a = CONFIG["action"]
    if a["kind"] == "discrete":
        return np.asarray(a["table"], np.float64)[np.asarray(action)]
    return np.asarray(action, np.float64)


def to_unicycle(wheels):
    """Clipped wheel speeds [n, 2] of magic_mj's robot -> Robotarium commands [2, n] (v [m/s],
    w [rad/s]): the motion the policy was trained to expect (magic_mj's wheel radius and axle),
    thresholded per wheel for the Robotarium's robot (its release's wheel radius and base length,
    the simulator's `_threshold`) a hair inside the limit, so that rounding never reads as an
    actuator error."""
    rb, ra = CONFIG["task"]["robot"], CONFIG["robotarium"]
    left, right = wheels[:, 0], wheels[:, 1]
    v = rb["wheel_radius"] * (left + right) / 2
    w = rb["wheel_radius"] * (right - left) / rb["axle_length"]
    r, length = ra["wheel_radius"], ra["base_length"]
    limit = ra["max_wheel_speed"] * (1.0 - 1e-9)
    wl = np.clip((2 * v - length * w) / (2 * r), -limit, limit)
    wr = np.clip((2 * v + length * w) / (2 * r), -limit, limit)
    return np.stack([r * (wl + wr) / 2, r * (wr - wl) / length])


def command(world, poses, cmd, barrier_cfg):
    """This step's wheel speeds of every robot: scripted robots, the learners' held decision, the
    barrier filter, then the per-wheel clip of magic_mj's robots. -> clipped wheels [n, 2]."""
    wheels = world.scripted_wheels(poses)
    wheels[world.learners] = world.learner_wheels(cmd)[world.rows]
    if barrier_cfg is not None:
        wheels = barrier.filter_wheels(np, barrier.numpy_loop, barrier_cfg, poses, wheels)
    limit = CONFIG["task"]["robot"]["max_wheel_speed"]
    return np.clip(wheels, -limit, limit)


def make_robotarium(n, show_figure, sim_in_real_time, poses0):
    """The Robotarium object with the robots at poses0 [n, 3]. -> (it, whether it shows a figure).
    The packaged simulator (robotarium-python-simulator 0.0.0) draws its robots with positional
    matplotlib arguments that matplotlib 3.6 made keyword-only: with a newer matplotlib its
    figure cannot be built, and the experiment runs without it rather than stopping."""
    kwargs = {"number_of_robots": n, "sim_in_real_time": sim_in_real_time, "initial_conditions": poses0.T.copy()}
    try:
        return robotarium.Robotarium(show_figure=show_figure, **kwargs), show_figure
    except TypeError as e:
        if not show_figure:
            raise
        print(f"The Robotarium figure could not be drawn with this matplotlib ({e}); running without it.")
        return robotarium.Robotarium(show_figure=False, **kwargs), False


def run_episode(seed=None, show_figure=True, sim_in_real_time=True, use_barrier=None, deterministic=None, record=False):
    """One episode on the Robotarium. Returns the task's metrics, the decisions taken, the
    iterations run, the simulator's error counts and (record) the poses [T+1, n, 3] and
    commands [T, n, 2] (v, w) it saw."""
    run = CONFIG["run"]
    seed = run["seed"] if seed is None else seed
    use_barrier = run["barrier"]["enabled"] if use_barrier is None else use_barrier
    deterministic = run["deterministic"] if deterministic is None else deterministic
    barrier_cfg = barrier.BarrierConfig(**{**run["barrier"]["config"], "boundary": tuple(run["barrier"]["config"]["boundary"])})
    barrier_cfg = barrier_cfg if use_barrier else None
    rng = np.random.default_rng(seed)
    world = world_lib.make(CONFIG["task"])
    poses0 = world.reset(rng)
    n = world.n_robots
    r, show_figure = make_robotarium(n, show_figure, sim_in_real_time, poses0)
    if show_figure:
        world.draw(getattr(r, "axes", None) or r._axes_handle)
    policy = make_policy()
    carry = policy.initial_carry(world.n_agents)
    every = CONFIG["task"]["decision_every"]
    total = CONFIG["task"]["max_steps"] * every
    cmd = np.zeros((world.n_agents, 2))
    last_wheels = np.zeros((world.n_agents, 2))
    vels = np.zeros((n, 3))
    uni = np.zeros((2, n))
    prev, t, it = None, 0, 0
    trace_poses, trace_cmds = [], []
    for it in range(total + 1):
        poses = np.array(r.get_poses()).T.copy()
        if record:
            trace_poses.append(poses)
        if prev is not None:
            done, _ = world.advance(prev, poses, uni.T)  # the rules after the last 0.033 s
            if show_figure:
                world.update_drawing()
            if done:
                break
        if it == total:
            break
        if it % every == 0:
            obs = world.observe(poses, vels, last_wheels, t)
            out, carry = policy.forward(obs, world.alive(), carry, rng=rng, deterministic=deterministic)
            cmd = wheels_of(policy.act(out, rng, deterministic))
            t += 1
        clipped = command(world, poses, cmd, barrier_cfg)
        uni = to_unicycle(clipped)
        last_wheels = clipped[np.maximum(world.agent_robot, 0)] * (world.agent_robot >= 0)[:, None]
        vels = np.stack([uni[0] * np.cos(poses[:, 2]), uni[0] * np.sin(poses[:, 2]), uni[1]], axis=1)
        if record:
            trace_cmds.append(uni.T.copy())
        r.set_velocities(np.arange(n), uni.copy())
        r.step()
        prev = poses
    errors = dict(getattr(r, "_errors", {}))
    r.call_at_scripts_end()
    result = {"seed": seed, "decisions": t, "iterations": it, **world.metrics(),
              "errors": {k: int(errors.get(k, 0)) for k in ("boundary", "collision", "actuator")}}  # fmt: skip
    if record:
        result["poses"] = np.stack(trace_poses)
        result["commands"] = np.stack(trace_cmds) if trace_cmds else np.zeros((0, n, 2))
    return result


if __name__ == "__main__":
    summary = run_episode()
    print(json.dumps({k: v for k, v in summary.items() if k not in ("poses", "commands")}))
