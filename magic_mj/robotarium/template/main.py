"""A magic_mj policy as a Robotarium experiment (written by `magic-mj export-robotarium`).

Upload every file of this folder (flat: .py and .npy only) to the Robotarium and choose main.py as
the main file. Run it locally with the Robotarium Python simulator V2 installed (its repository,
github.com/robotarium/robotarium_python_simulator: `pip install .` in a clone): `python main.py`
(`--help`: a seed, a shorter run, no real-time throttle, no figure). It imports numpy, matplotlib, the simulator
(`rps`) and its sibling files only.

As in the Robotarium's V2 examples: `Robotarium(number_of_robots=..., initial_conditions=...)`
(which first drives the robots from their chargers to the start), then per 0.033 s iteration
get_poses, the commands, set_velocities, step; `debug()` at the end. Every `decision_every` steps
the policy (numpy_policy.py, the trained network's forward pass) reads the task's observations
(world.py: rules, observations, scripted robots, and the virtual ball or prey, drawn on the
figure) and chooses wheel speeds for its robots; the scripted robots get theirs from the task; the
barrier certificate the policy was trained with (barrier.py) filters all of them when enabled; each
wheel is clipped to the limit as magic_mj's robots are, and the result goes out as unicycle
commands (v, w): with CONFIG["run"]["motor_model"] the speeds magic_mj's robot reaches under those
wheels in the step (its motors' lag, world.motor_step), so that the simulator's kinematic robots
move as the ones the policy was trained on. The ball is placed in front of attacker 0 where the initialization left it.
Every random draw (the start, the policy, the simulator's initialization and noise) is seeded by
the episode's seed, so one seed gives one episode.
"""

import argparse
import json
import os
import random
import sys

import numpy as np
import rps.robotarium as robotarium

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

import barrier  # noqa: E402
import experiment_config  # noqa: E402
import numpy_policy  # noqa: E402
import world as world_lib  # noqa: E402

CONFIG = experiment_config.CONFIG
ERROR_KEYS = ("robots_outside_boundaries", "robots_too_close", "exceeded_actuator_limits")
"""The Robotarium V2 simulator's error counts (`ARobotarium._validate`)."""


def load_weights():
    """weights.npy (one flat float32 array) -> {"<module>/<param>": array} by CONFIG["weights"]."""
    flat = np.load(os.path.join(HERE, "weights.npy"))
    return {
        name: flat[start : start + int(np.prod(shape))].reshape(shape)
        for name, shape, start in CONFIG["weights"]
    }


WEIGHTS = load_weights()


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
    rb = CONFIG["task"]["robot"]
    left, right = wheels[:, 0], wheels[:, 1]
    v = rb["wheel_radius"] * (left + right) / 2
    w = rb["wheel_radius"] * (right - left) / rb["axle_length"]
    return threshold(np.stack([v, w]))


def threshold(uni):
    """Unicycle commands [2, n] thresholded per wheel for the Robotarium's robot (as `to_unicycle`)."""
    ra = CONFIG["robotarium"]
    r, length = ra["wheel_radius"], ra["base_length"]
    limit = ra["max_wheel_speed"] * (1.0 - 1e-9)
    wl = np.clip((2 * uni[0] - length * uni[1]) / (2 * r), -limit, limit)
    wr = np.clip((2 * uni[0] + length * uni[1]) / (2 * r), -limit, limit)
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


def seed_everything(seed):
    """One seed for every random draw: ours (returned) and the global `random` and `np.random`
    that the simulator's initialization (charger slots, deadlock waypoints) and sensor noise use."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    return np.random.default_rng(seed)


SETTLE_TOLERANCE = 0.02
"""rad: the turn in place after the initialization ends when every heading is this close."""
SETTLE_LIMIT = 150
"""Iterations the turn in place may take at most (it needs about 40)."""


def assign_chargers(chargers, intended):
    """slot [n]: the simulator's robot (and charger) that plays each of our robots, the assignment
    of chargers [2, n] to starts [n, 2] with the least total squared distance (paths that do not
    cross; exhaustive for up to 8 robots, else scipy's linear_sum_assignment, else greedy)."""
    n = intended.shape[0]
    cost = np.sum((intended[:, None, :2] - chargers.T[None, :, :2]) ** 2, axis=-1)  # [ours, charger]
    if n <= 8:
        import itertools

        best = min(itertools.permutations(range(n)), key=lambda perm: sum(cost[i, perm[i]] for i in range(n)))
        return np.asarray(best, np.int64)
    try:
        from scipy.optimize import linear_sum_assignment

        return np.asarray(linear_sum_assignment(cost)[1], np.int64)
    except ImportError:
        slot, free = np.zeros(n, np.int64), set(range(n))
        for i in np.argsort(cost.min(axis=1)):
            slot[i] = min(free, key=lambda j: cost[i, j])
            free.remove(slot[i])
        return slot


def initialization_targets(intended):
    """(targets [3, n], slot [n]) for the simulator's initialization: which of its robots plays each
    of ours (`assign_chargers`: the nearest chargers, so that no robot drives through the others'
    starts, where the initialization's barrier can lock them for good), and the poses it is asked
    to reach: the starts' positions, each heading the bearing from the robot's charger to its
    start, so that the robot arrives facing about the way the initialization wants it. (Its
    controller reaches a position first and turns on the spot last; a robot that must turn far
    there dithers at the edge of the position tolerance and never finishes.) The chargers are the
    simulator's own draw (`generate_initial_poses` from the global `random`), made here from a copy
    of that RNG's state, so that the constructor draws the same ones."""
    from rps.robotarium_abc import ARobotarium
    from rps.utilities.misc import generate_initial_poses

    b, d = ARobotarium.BOUNDARIES, ARobotarium.ROBOT_DIAMETER
    state = random.getstate()
    chargers = generate_initial_poses(intended.shape[0], width=b[1] - b[0] - d, height=b[3] - b[2] - d)
    random.setstate(state)
    slot = assign_chargers(chargers, intended)
    targets = np.zeros((3, intended.shape[0]))
    targets[:2, slot] = intended[:, :2].T
    targets[2, slot] = np.arctan2(intended[:, 1] - chargers[1, slot], intended[:, 0] - chargers[0, slot])
    return targets, slot


def settle(r, intended, slot, limit=SETTLE_LIMIT):
    """After the initialization: turn every robot on the spot to its start heading (yaw rate 3 x
    the heading error, at most 2.5 rad/s, well inside the wheels' limit). -> (iterations taken,
    the poses [3, n] in our robots' order, read by get_poses for the next step)."""
    n = intended.shape[0]
    for k in range(limit):
        poses = np.array(r.get_poses())[:, slot]
        err = world_lib.wrap(intended[:, 2] - poses[2])
        if np.all(np.abs(err) <= SETTLE_TOLERANCE):
            return k, poses
        r.set_velocities(slot, np.stack([np.zeros(n), np.clip(3.0 * err, -2.5, 2.5)]))
        r.step()
    return limit, np.array(r.get_poses())[:, slot]


def run_episode(seed=None, show_figure=True, sim_in_real_time=True, use_barrier=None, deterministic=None,
                record=False, initialize=True, max_iterations=None, report=True, motor_model=None):  # fmt: skip
    """One episode on the Robotarium. use_barrier: True/False (the trained certificate, barrier.py)
    or "rps" (the simulator's own `create_uni_barrier_certificate_with_boundary` with its V2
    defaults, on the (v, w) commands, for comparison); initialize: drive the robots from the
    chargers to the start first (the testbed always does). Returns the task's metrics, the
    decisions taken, the iterations run, the initialization's iterations, the simulator's error
    counts, the start poses [n, 3] the robots reached and the ball's start, and (record) the poses
    [T+1, n, 3] and commands [T, n, 2] (v, w) it saw. motor_model (default CONFIG["run"]): send
    the speeds magic_mj's robot reaches under the clipped wheels (`world.motor_step`) instead of
    the clipped command, and observe the modelled velocities, as the MJX robots' are observed."""
    run = CONFIG["run"]
    seed = run["seed"] if seed is None else seed
    use_barrier = run["barrier"]["enabled"] if use_barrier is None else use_barrier
    deterministic = run["deterministic"] if deterministic is None else deterministic
    rb = CONFIG["task"]["robot"]
    motor = (
        rb.get("motor") if (run.get("motor_model", False) if motor_model is None else motor_model) else None
    )
    bfields = run["barrier"]["config"]
    barrier_cfg = (
        barrier.BarrierConfig(**{**bfields, "boundary": tuple(bfields["boundary"])})
        if use_barrier is True
        else None
    )
    rps_barrier = None
    if use_barrier == "rps":
        from rps.utilities.barrier_certificates import create_uni_barrier_certificate_with_boundary

        rps_barrier = create_uni_barrier_certificate_with_boundary()
    rng = seed_everything(seed)
    world = world_lib.make(CONFIG["task"])
    intended = world.reset(rng)
    n = world.n_robots
    targets, slot = initialization_targets(intended) if initialize else (intended.T.copy(), np.arange(n))
    r = robotarium.Robotarium(number_of_robots=n, show_figure=show_figure, sim_in_real_time=sim_in_real_time,
                              initial_conditions=targets, skip_initialization=not initialize)  # fmt: skip
    init_iterations = int(getattr(r, "_iteration", 0))
    settle_iterations, first = settle(r, intended, slot) if initialize else (0, None)
    policy = make_policy()
    carry = policy.initial_carry(world.n_agents)
    every = CONFIG["task"]["decision_every"]
    total = CONFIG["task"]["max_steps"] * every
    if max_iterations is not None:
        total = min(total, int(max_iterations))
    cmd = np.zeros((world.n_agents, 2))
    last_wheels = np.zeros((world.n_agents, 2))
    vels = np.zeros((n, 3))
    uni = np.zeros((2, n))
    motor_state = np.zeros(
        (n, 2)
    )  # the modelled robots' (forward speed, yaw rate), at rest after the initialization
    prev, t, it, start = None, 0, 0, None
    trace_poses, trace_cmds = [], []
    for it in range(total + 1):
        poses = (np.array(r.get_poses())[:, slot] if first is None else first).T.copy()
        first = None
        if motor is not None:  # the modelled velocities, world frame, as MJX observes its robots'
            speed, turn = motor_state[:, 0], motor_state[:, 1]
            vels = np.stack([speed * np.cos(poses[:, 2]), speed * np.sin(poses[:, 2]), turn], axis=1)
        if start is None:  # where the initialization left the robots: the episode starts here
            start = poses.copy()
            world.start(start)
            if show_figure:
                world.draw(r._axes_handle)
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
        if motor is not None:
            motor_state, body = world_lib.motor_step(motor_state, clipped, motor, rb["wheel_radius"], rb["axle_length"],
                                                     rb["control_dt"])  # fmt: skip
            uni = threshold(body.T)
        else:
            uni = to_unicycle(clipped)
        if rps_barrier is not None:
            uni = threshold(rps_barrier(uni, poses.T.copy()))
        last_wheels = clipped[np.maximum(world.agent_robot, 0)] * (world.agent_robot >= 0)[:, None]
        if motor is None:
            vels = np.stack([uni[0] * np.cos(poses[:, 2]), uni[0] * np.sin(poses[:, 2]), uni[1]], axis=1)
        if record:
            trace_cmds.append(uni.T.copy())
        r.set_velocities(slot, uni.copy())  # our robot i is the simulator's robot slot[i]
        r.step()
        prev = poses
    errors = dict(getattr(r, "_errors", {}))
    if report:
        r.debug()
    result = {"seed": seed, "decisions": t, "iterations": it, "init_iterations": init_iterations,
              "settle_iterations": settle_iterations, **world.metrics(),
              "errors": {k: int(errors.get(k, 0)) for k in ERROR_KEYS}, "start": start.tolist(),
              "intended_start": intended.tolist(), "ball_start": getattr(world, "ball_start", None)}  # fmt: skip
    if record:
        result["poses"] = np.stack(trace_poses)
        result["commands"] = np.stack(trace_cmds) if trace_cmds else np.zeros((0, n, 2))
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description="The exported policy's episode on the Robotarium.")
    parser.add_argument("--seed", type=int, default=None, help="episode seed (default: the export's)")
    parser.add_argument("--max-iterations", type=int, default=None, help="stop after this many iterations")
    parser.add_argument("--fast", action="store_true", help="not throttled to real time")
    parser.add_argument("--no-figure", action="store_true", help="headless (and --fast)")
    a = parser.parse_args(argv)
    summary = run_episode(seed=a.seed, show_figure=not a.no_figure, sim_in_real_time=not (a.fast or a.no_figure),
                          max_iterations=a.max_iterations)  # fmt: skip
    print(json.dumps({k: v for k, v in summary.items() if k not in ("poses", "commands")}))


if __name__ == "__main__":
    main()
