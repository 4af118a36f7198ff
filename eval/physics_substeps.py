"""How many physics substeps per 0.033 s control step: accuracy and stability against the count.

    python eval/physics_substeps.py [--json]

For each substep count (planar and wheeled), on the 5-robot soccer scene in C MuJoCo (the same
model MJX steps), it measures: the top speed reached at full forward command, the turn rate in
place, the deepest hull-hull penetration when two robots drive head-on at top speed, how far a
ball shot at 2 m/s into a wall gets past the wall's inner face (the deepest of 8 starts a fraction
of a substep apart, since the depth depends on where a substep boundary falls), and the largest
robot speed over 2,000 control steps of random held wheel commands (energy blow-up shows as a
speed far above 0.2 m/s).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from magic_mj import robot, scene
from magic_mj.physics import CpuPhysics


def poses_qpos(sc, poses, ball):
    import mujoco

    d = mujoco.MjData(sc.model)
    for i, (x, y, yaw) in enumerate(poses):
        a = sc.robot_qpos_adr[i]
        if sc.fidelity == "planar":
            d.qpos[a : a + 3] = (x, y, yaw)
        else:
            d.qpos[a : a + 3] = (x, y, robot.WHEEL_RADIUS)
            d.qpos[a + 3 : a + 7] = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))
    d.qpos[sc.ball_qpos_adr : sc.ball_qpos_adr + 2] = ball
    return d


def pose(sc, d, i):
    a = sc.robot_qpos_adr[i]
    if sc.fidelity == "planar":
        return d.qpos[a : a + 3].copy()
    q = d.qpos[a + 3 : a + 7]
    return np.array(
        [
            d.qpos[a],
            d.qpos[a + 1],
            np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)),
        ]
    )


def vel(sc, d, i):
    a = sc.robot_qvel_adr[i]
    return np.array([d.qvel[a], d.qvel[a + 1], d.qvel[a + 2] if sc.fidelity == "planar" else d.qvel[a + 5]])


def measure(fidelity: str, substeps: int) -> dict:
    import mujoco

    sc = scene.build(scene.SceneConfig(fidelity=fidelity, substeps=substeps))
    cpu = CpuPhysics(sc)
    full = robot.MAX_WHEEL_SPEED

    def drive(d, cmd, n):
        cpu.data = d
        for _ in range(n):
            cpu.step(cmd)
        return d

    spread = [[-1.2, 0.6, 0.0], [0.5, 0.5, 0.0], [-0.5, -0.5, 0.0], [1.0, -0.5, 0.0], [0.0, 0.0, 0.0]]
    cmd = np.zeros((5, 2))
    cmd[0] = full
    cmd[1] = [-full, full]
    d = drive(poses_qpos(sc, spread, (0.0, -0.8)), cmd, 45)
    v = vel(sc, d, 0)
    top = float(np.hypot(v[0], v[1]))
    turn = float(vel(sc, d, 1)[2])
    # Head-on at top speed.
    headon = [[-0.3, 0.0, 0.0], [0.3, 0.0, np.pi], [-1.0, 0.7, 0.0], [1.0, 0.7, 0.0], [1.0, -0.7, 0.0]]
    cmd = np.zeros((5, 2))
    cmd[:2] = full
    d = poses_qpos(sc, headon, (0.0, -0.8))
    cpu.data = d
    mujoco.mj_forward(sc.model, d)
    gap = np.inf
    for _ in range(60):
        cpu.step(cmd)
        gap = min(gap, float(np.linalg.norm(pose(sc, d, 0)[:2] - pose(sc, d, 1)[:2])))
    penetration = max(0.0, robot.ROBOT_DIAMETER - gap)
    # Ball shot at the top side wall at 2 m/s, from 8 starts spread over one substep's travel.
    past = -np.inf
    for y0 in 0.7 + np.arange(8) / 8 * 2.0 * sc.model.opt.timestep:
        d = poses_qpos(sc, spread, (0.0, y0))
        d.qvel[sc.ball_qvel_adr + 1] = 2.0
        mujoco.mj_forward(sc.model, d)
        for _ in range(20 * substeps):
            mujoco.mj_step(sc.model, d)
            past = max(
                past,
                float(d.qpos[sc.ball_qpos_adr + 1]) + sc.config.params.ball_radius - robot.ARENA_BOUNDS[3],
            )
    # Random held commands: the fastest robot speed seen.
    rng = np.random.default_rng(0)
    d = poses_qpos(sc, spread, (0.3, 0.3))
    cpu.data = d
    fastest = 0.0
    for k in range(2000):
        if k % 30 == 0:
            cmd = np.clip(rng.uniform(-full, full, (5, 2)) + 0.5 * full, -full, full)
        cpu.step(cmd)
        fastest = max(fastest, max(float(np.hypot(*vel(sc, d, i)[:2])) for i in range(5)))
    return {
        "fidelity": fidelity,
        "substeps": substeps,
        "timestep_ms": round(1000 * sc.model.opt.timestep, 3),
        "top_speed_m_s": round(top, 4),
        "turn_rate_rad_s": round(turn, 3),
        "headon_penetration_mm": round(1000 * penetration, 2),
        "ball_past_wall_mm": round(1000 * past, 2),
        "max_robot_speed_random_m_s": round(fastest, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [measure("planar", n) for n in (1, 2, 3, 4, 6)] + [measure("wheeled", n) for n in (6, 8, 12, 16)]
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    keys = list(rows[0])
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(str(r[k]) for k in keys))


if __name__ == "__main__":
    main()
