"""The MJX-to-Robotarium-V2 gap of an exported soccer policy, taken apart (issue 35 item 6).

One exported experiment (its `main.py`, `world.py`, `numpy_policy.py`, barrier) plays the same
episode (same start, same seed, so the same random draws of the MAGIC Scheduler in the same order)
under interchangeable physics, without the Robotarium's initialization:

- robots "kinematic": V2's unicycle (Euler steps of the thresholded (v, w) command, as
  `Robotarium.step`), the observed velocities the commands (the export before the motor model);
- robots "lagged": the same unicycle under the speeds `world.motor_step` gives MJX's robot, the
  observed velocities the modelled ones (the export with `CONFIG["run"]["motor_model"]`);
- robots "mujoco": magic_mj's planar robots stepped by C MuJoCo (traction-limited wheels), the
  observed velocities the physical ones (as the MJX env);
- ball "world": the export's virtual ball (`world.py`); ball "mujoco": MuJoCo's ball in the same
  C MuJoCo scene (only with mujoco robots).

    python -m eval.robotarium_gap --export /tmp/exp --seeds 0 100 --variants kinematic/world mujoco/mujoco
    python -m eval.robotarium_gap --export /tmp/exp --seeds 0 40 --variants lagged/world lagged/world/alt

(a variant "robots/ball/alt" plays the same start with the policy's draws from another Generator:
how often the Scheduler's draws alone change an episode's outcome)

prints per variant the success rate and the paired differences. Times: a few seconds an episode.
C MuJoCo is not MJX for these robots: its implicitfast step keeps only the diagonal of the wheels'
damping and none of a capped wheel's, so at headings off the axes its robots accelerate more
slowly than MJX's (from rest at yaw -0.566, one 11 ms substep at full forward: 0.028 m/s in C
MuJoCo 4.0.1, 0.052 m/s in MJX, as at yaw 0); the "mujoco" robots are a neighbour of MJX's, not
MJX's. `ball_one_step` compares the export's ball with MuJoCo's under the same robot motion.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


def scene_physics(export_dir):
    """(scene, C MuJoCo model, data) of the export's source run's soccer env (planar)."""
    import mujoco

    from magic_mj.robotarium import check

    loaded = check._load(export_dir, True)
    scene = loaded.env.scene
    return scene, scene.model, mujoco.MjData(scene.model)


def _set_world(scene, model, data, poses, ball):
    import mujoco

    mujoco.mj_resetData(model, data)
    for i, adr in enumerate(scene.robot_qpos_adr):
        data.qpos[adr : adr + 3] = poses[i]
    if ball is not None:
        data.qpos[scene.ball_qpos_adr : scene.ball_qpos_adr + 2] = ball
    mujoco.mj_forward(model, data)


def _read(scene, data):
    poses = np.stack([data.qpos[a : a + 3] for a in scene.robot_qpos_adr]).copy()
    poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
    vels = np.stack([data.qvel[a : a + 3] for a in scene.robot_qvel_adr]).copy()
    ball = data.qpos[scene.ball_qpos_adr : scene.ball_qpos_adr + 2].copy()
    ball_v = data.qvel[scene.ball_qvel_adr : scene.ball_qvel_adr + 2].copy()
    return poses, vels, ball, ball_v


MOTOR = {
    "mass": 0.25,
    "inertia_z": 0.5 * 0.25 * 0.055**2,
    "gain": 4.0,
    "force_limit": 0.25 * 9.81 / 2,
    "substeps": 3,
}
"""magic_mj.robot.PhysicalParams' defaults as `world.motor_step` takes them."""

FAR = np.array([0.0, 5.0])
"""m: where the MuJoCo ball is parked when the virtual ball plays (outside every wall)."""


def episode(main, seed, robots="kinematic", ball="world", physics=None, max_iterations=None, draws=None):
    """One episode of the exported experiment `main` (its module) from the task's intended start
    of `seed`, robots and ball as the module docstring says; the policy's random draws (the
    Scheduler's graphs) continue the seed's Generator, or come from `default_rng(draws)` when given
    (the same start with other draws). -> dict of the outcome, decisions."""
    import mujoco

    cfg = main.CONFIG
    rng = main.seed_everything(seed)
    world = main.world_lib.make(cfg["task"])
    poses = world.reset(rng)
    world.start(poses)
    if draws is not None:
        rng = np.random.default_rng(draws)
    run = cfg["run"]
    bfields = run["barrier"]["config"]
    barrier_cfg = (
        main.barrier.BarrierConfig(**{**bfields, "boundary": tuple(bfields["boundary"])})
        if run["barrier"]["enabled"]
        else None
    )
    policy = main.make_policy()
    carry = policy.initial_carry(world.n_agents)
    every = cfg["task"]["decision_every"]
    total = cfg["task"]["max_steps"] * every if max_iterations is None else max_iterations
    dt = cfg["task"]["robot"]["control_dt"]
    n = world.n_robots
    if robots == "mujoco":
        scene, model, data = physics
        _set_world(scene, model, data, poses, world.ball if ball == "mujoco" else FAR)
        drive = scene.drive_actuator.reshape(-1)
    motor_state = np.zeros((n, 2))
    cmd = np.zeros((world.n_agents, 2))
    last_wheels = np.zeros((world.n_agents, 2))
    vels = np.zeros((n, 3))
    t, it = 0, 0
    for it in range(total):
        if it % every == 0:
            obs = world.observe(poses, vels, last_wheels, t)
            out, carry = policy.forward(
                obs, world.alive(), carry, rng=rng, deterministic=run["deterministic"]
            )
            cmd = main.wheels_of(policy.act(out, rng, run["deterministic"]))
            t += 1
        clipped = main.command(world, poses, cmd, barrier_cfg)
        last_wheels = clipped[np.maximum(world.agent_robot, 0)] * (world.agent_robot >= 0)[:, None]
        prev = poses
        if robots in ("kinematic", "lagged"):
            if robots == "lagged":
                rb = cfg["task"]["robot"]
                motor = rb.get("motor") or MOTOR
                motor_state, body = main.world_lib.motor_step(
                    motor_state, clipped, motor, rb["wheel_radius"], rb["axle_length"], dt
                )
                uni = main.threshold(body.T)
            else:
                uni = main.to_unicycle(clipped)
            poses = poses.copy()
            poses[:, 0] += dt * uni[0] * np.cos(prev[:, 2])
            poses[:, 1] += dt * uni[0] * np.sin(prev[:, 2])
            poses[:, 2] = main.world_lib.wrap(prev[:, 2] + dt * uni[1])
            vels = np.stack([uni[0] * np.cos(prev[:, 2]), uni[0] * np.sin(prev[:, 2]), uni[1]], axis=1)
            if robots == "lagged":
                vels = np.stack(
                    [
                        motor_state[:, 0] * np.cos(poses[:, 2]),
                        motor_state[:, 0] * np.sin(poses[:, 2]),
                        motor_state[:, 1],
                    ],
                    axis=1,
                )
            done, _ = world.advance(prev, poses, uni.T)
        else:
            data.ctrl[:] = 0.0
            data.ctrl[drive] = np.clip(clipped.reshape(-1), -12.5, 12.5)
            for _ in range(scene.config.n_substeps):
                mujoco.mj_step(model, data)
            poses, vels, b, bv = _read(scene, data)
            if ball == "mujoco":
                world.ball, world.ball_v = b, bv
                done, _ = world._rules(poses)
            else:
                fwd = vels[:, 0] * np.cos(poses[:, 2]) + vels[:, 1] * np.sin(poses[:, 2])
                done, _ = world.advance(prev, poses, np.stack([fwd, vels[:, 2]], axis=1))
        if done:
            break
    m = world.metrics()
    return {
        "seed": seed,
        "success": m["success"],
        "outcome": m["outcome"],
        "decisions": t,
        "iterations": it + 1,
    }


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--export", required=True)
    ap.add_argument("--seeds", type=int, nargs=2, default=(0, 50))
    ap.add_argument("--variants", nargs="+", default=["kinematic/world", "mujoco/mujoco"])
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    from magic_mj.robotarium import check

    main_mod = check.load_experiment(a.export)
    physics = scene_physics(a.export) if any(v.startswith("mujoco") for v in a.variants) else None
    res = {v: [] for v in a.variants}
    for seed in range(*a.seeds):
        row = []
        for v in a.variants:
            r, b, *alt = v.split("/")  # "robots/ball[/alt]": alt, the policy's draws from another Generator
            e = episode(main_mod, seed, r, b, physics, draws=10**6 + seed if alt else None)
            res[v].append(e)
            row.append(f"{v}={e['outcome']}:{e['decisions']}")
        print(seed, *row, flush=True)
    base = np.array([e["success"] for e in res[a.variants[0]]])
    for v in a.variants:
        s = np.array([e["success"] for e in res[v]])
        d = s - base
        se = d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else 0.0
        print(
            f"{v}: success {s.mean():.3f}; minus {a.variants[0]}: {d.mean():+.3f} +- {se:.3f} "
            f"(only this {int(np.sum((s > 0) & (base == 0)))}, only base {int(np.sum((s == 0) & (base > 0)))})"
        )
    if a.out:
        with open(a.out, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())


def ball_one_step(main, seed, physics, max_iterations=None):
    """The export's ball against MuJoCo's, one control step at a time: a mujoco/mujoco episode of
    `seed`, and at every control step the virtual ball (`world.py`) set to MuJoCo's ball (position,
    velocity) and moved by the robots' recorded motion. -> [T, 5] rows (MuJoCo ball speed after the
    step [m/s], position error [m], velocity error [m/s], touching (a hull within 2 mm), the
    MuJoCo ball's speed before)."""
    import mujoco

    cfg = main.CONFIG
    rng = main.seed_everything(seed)
    world = main.world_lib.make(cfg["task"])
    poses = world.reset(rng)
    world.start(poses)
    shadow = main.world_lib.make(cfg["task"])
    shadow.start(poses)
    bfields = cfg["run"]["barrier"]["config"]
    barrier_cfg = main.barrier.BarrierConfig(**{**bfields, "boundary": tuple(bfields["boundary"])})
    policy = main.make_policy()
    carry = policy.initial_carry(world.n_agents)
    every = cfg["task"]["decision_every"]
    total = cfg["task"]["max_steps"] * every if max_iterations is None else max_iterations
    scene, model, data = physics
    _set_world(scene, model, data, poses, world.ball)
    drive = scene.drive_actuator.reshape(-1)
    cmd = np.zeros((world.n_agents, 2))
    last_wheels = np.zeros((world.n_agents, 2))
    vels = np.zeros((world.n_robots, 3))
    reach = world.radius + world.b["radius"]
    rows, t = [], 0
    _, _, b, bv = _read(scene, data)
    for it in range(total):
        if it % every == 0:
            obs = world.observe(poses, vels, last_wheels, t)
            out, carry = policy.forward(obs, world.alive(), carry, rng=rng, deterministic=True)
            cmd = main.wheels_of(policy.act(out, rng, True))
            t += 1
        clipped = main.command(world, poses, cmd, barrier_cfg)
        last_wheels = clipped[np.maximum(world.agent_robot, 0)] * (world.agent_robot >= 0)[:, None]
        prev = poses
        data.ctrl[:] = 0.0
        data.ctrl[drive] = np.clip(clipped.reshape(-1), -12.5, 12.5)
        for _ in range(scene.config.n_substeps):
            mujoco.mj_step(model, data)
        poses, vels, b1, bv1 = _read(scene, data)
        shadow.ball, shadow.ball_v = b.copy(), bv.copy()
        fwd = vels[:, 0] * np.cos(poses[:, 2]) + vels[:, 1] * np.sin(poses[:, 2])
        shadow.advance(prev, poses, np.stack([fwd, vels[:, 2]], axis=1))
        touch = np.min(np.linalg.norm(poses[:, :2] - b1, axis=1)) < reach + 0.002
        rows.append(
            [
                np.hypot(*bv1),
                np.hypot(*(shadow.ball - b1)),
                np.hypot(*(shadow.ball_v - bv1)),
                float(touch),
                np.hypot(*bv),
            ]
        )
        world.ball, world.ball_v = b1, bv1
        b, bv = b1, bv1
        done, _ = world._rules(poses)
        if done:
            break
    return np.array(rows)
