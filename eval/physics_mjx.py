"""The validation figures of docs/physics.md, measured under MJX (float32) beside C MuJoCo (float64).

    python eval/physics_mjx.py [--json]

On the 5-robot soccer scene, both fidelities: top speed at full forward after 1.5 s; turn rate in
place at +-12.5 rad/s; a ball rolled at 0.6 m/s, its speed after 1 s and 3.3 s; a ball shot at
2 m/s into the top wall from 8 starts a fraction of a substep apart, the deepest it gets past the
wall's face (every substep); the worst whole-state (qpos, qvel) difference between MJX and C
MuJoCo over 100 control steps of held commands with robot-ball and robot-wall contacts; and the
same difference when every robot's wheels reverse at random each control step (the drives then
saturate their force limit, see docs/physics.md).
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from magic_mj import robot, scene
from magic_mj.physics import CpuPhysics, Physics

FULL = robot.MAX_WHEEL_SPEED
SPREAD = [[-1.2, 0.6, 0.0], [0.5, 0.5, 0.3], [-0.5, -0.5, 0.0], [1.0, -0.5, 0.0], [0.0, 0.0, 0.0]]
CONTACTS = [[0.0, 0.0, 0.0], [0.8, -0.5, 0.0], [-0.8, 0.5, 0.0], [-0.3, -0.56, np.pi], [1.45, 0.7, 0.3]]


def _twin_run(ph, cpu, ps, cmds):
    """The same commands [T, 5, 2] through MJX and C MuJoCo: (MJX qpos, qvel [T, ...], C ditto)."""

    def body(s, c):
        s = ph.step(s, c)
        return s, (s.qpos, s.qvel)

    _, (qm, vm) = jax.jit(lambda s, c: jax.lax.scan(body, s, c))(ps, jnp.asarray(cmds))
    cpu.set_state(jax.tree.map(np.asarray, ps))
    qc, vc = [], []
    for c in cmds:
        cpu.step(c)
        qc.append(cpu.data.qpos.copy())
        vc.append(cpu.data.qvel.copy())
    return np.asarray(qm), np.asarray(vm), np.array(qc), np.array(vc)


def _ball_roll(sc, ph, cpu):
    """Ball speed [m/s] after 30 and 100 control steps from 0.6 m/s, MJX and C MuJoCo."""
    ps = ph.make_state(jnp.asarray(SPREAD, jnp.float32), jnp.asarray([-0.3, -0.8], jnp.float32))
    qvel = ps.qvel.at[sc.ball_qvel_adr].set(0.6)
    if sc.fidelity == "wheeled":
        qvel = qvel.at[sc.ball_qvel_adr + 4].set(0.6 / sc.config.params.ball_radius)
    _, vm, _, vc = _twin_run(ph, cpu, ps.replace(qvel=qvel), np.zeros((100, 5, 2), np.float32))
    a = sc.ball_qvel_adr
    speed = {"mjx": np.linalg.norm(vm[:, a : a + 2], axis=1), "c": np.linalg.norm(vc[:, a : a + 2], axis=1)}
    return {
        f"ball_speed_{t}_{k}": round(float(v[i]), 4)
        for k, v in speed.items()
        for t, i in (("1s", 29), ("3.3s", 99))
    }


def _ball_wall(sc, ph):
    """Deepest the ball gets past the top wall's face [mm] when shot at 2 m/s, over 8 phases."""
    h, v, r = sc.model.opt.timestep, 2.0, sc.config.params.ball_radius

    def run(y0):
        ps = ph.make_state(jnp.asarray(SPREAD, jnp.float32), jnp.stack([0.0, y0]))
        d = ph._data.replace(qpos=ps.qpos, qvel=ps.qvel.at[sc.ball_qvel_adr + 1].set(v))

        def body(d, _):
            d = mjx.step(ph.model, d)
            return d, d.qpos[sc.ball_qpos_adr + 1]

        return jax.lax.scan(body, d, None, length=20 * ph.n_substeps)[1].max()

    y0 = 0.7 + jnp.linspace(0.0, v * h, 8, endpoint=False)
    depth = np.asarray(jax.jit(jax.vmap(run))(y0)) + r - robot.ARENA_BOUNDS[3]
    return {
        "ball_past_wall_2ms_mm_max": round(1000 * float(depth.max()), 1),
        "v_times_h_mm": round(1000 * v * h, 1),
    }


def _drive(sc, ph, cpu):
    """Top speed [m/s] and turn rate [rad/s] under MJX; whole-state MJX vs C differences."""
    cmd = np.zeros((45, 5, 2), np.float32)
    cmd[:, 0] = FULL
    cmd[:, 1] = [-FULL, FULL]
    ps = ph.make_state(jnp.asarray(SPREAD, jnp.float32), jnp.asarray([0.0, -0.8], jnp.float32))
    _, vm, _, _ = _twin_run(ph, cpu, ps, cmd)
    v0, v1 = vm[-1, sc.robot_qvel_adr[0] :], vm[-1, sc.robot_qvel_adr[1] :]
    out = {"top_speed_m_s": round(float(np.hypot(v0[0], v0[1])), 4)}
    out["turn_rate_rad_s"] = round(float(v1[2] if sc.fidelity == "planar" else v1[5]), 4)
    held = np.full((100, 5, 2), FULL, np.float32)
    held[:, 1] = [-FULL, 0.7 * FULL]
    ps = ph.make_state(jnp.asarray(CONTACTS, jnp.float32), jnp.asarray([0.12, 0.0], jnp.float32))
    qm, vm, qc, vc = _twin_run(ph, cpu, ps, held)
    out["held_contacts_qpos_err"] = float(f"{np.abs(qm - qc).max():.2e}")
    out["held_contacts_qvel_err"] = float(f"{np.abs(vm - vc).max():.2e}")
    flips = np.sign(np.random.default_rng(5).standard_normal((40, 5, 2))).astype(np.float32) * FULL
    ps = ph.make_state(jnp.asarray(SPREAD, jnp.float32), jnp.asarray([0.3, 0.3], jnp.float32))
    qm, _, qc, _ = _twin_run(ph, cpu, ps, flips)
    out["reversals_qpos_err_40_steps"] = float(f"{np.abs(qm - qc).max():.2e}")
    return out


def measure(fidelity: str) -> dict:
    sc = scene.build(scene.SceneConfig(fidelity=fidelity))
    ph, cpu = Physics(sc), CpuPhysics(sc)
    out = {"fidelity": fidelity, "substeps": sc.config.n_substeps}
    out.update(_drive(sc, ph, cpu))
    out.update(_ball_roll(sc, ph, cpu))
    out.update(_ball_wall(sc, ph))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--fidelity", choices=scene.FIDELITIES, action="append", help="default: both")
    args = ap.parse_args()
    rows = [measure(f) for f in (args.fidelity or scene.FIDELITIES)]
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    for r in rows:
        print(" | ".join(f"{k}={v}" for k, v in r.items()))


if __name__ == "__main__":
    main()
