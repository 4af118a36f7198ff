"""Throughput of the physics and of full task steps, under MJX and in C MuJoCo.

`magic-mj bench --scene soccer-3v2 --fidelity planar --batch 8192 --steps 200 --json` prints one
JSON object. "Control steps" are 0.033 s steps of one environment (each `n_substeps` physics
steps); "env steps" are decision steps (`decision_every` control steps); agent steps are env steps
times the number of learning agents.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import mujoco
import numpy as np

from magic_mj import acting, robot
from magic_mj.tasks.registry import make
from magic_mj.tasks.robot_task import RobotTask


@dataclasses.dataclass(frozen=True)
class BenchResult:
    device: str
    scene: str
    fidelity: str
    batch: int
    steps: int
    n_substeps: int
    mode: str
    compile_s: float
    control_steps_per_s: float
    physics_steps_per_s: float
    env_steps_per_s: float | None
    agent_steps_per_s: float | None
    cpu_mujoco_control_steps_per_s: float
    nv: int
    ncon: int


def _device() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', str(d))}"


def time_call(fn, *args, repeats: int = 3) -> tuple[float, float]:
    """(compile + first call seconds, median seconds of the next `repeats` calls)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def cpu_mujoco_rate(env: RobotTask, control_steps: int = 2000, seed: int = 0) -> float:
    """Control steps/s of C MuJoCo (one thread) on the same scene with random wheel commands."""
    m = env.scene.model
    d = mujoco.MjData(m)
    state = env.reset(jax.random.key(seed))
    d.qpos[:] = np.asarray(state.physics.qpos)
    mujoco.mj_forward(m, d)
    rng = np.random.default_rng(seed)
    drive = env.scene.drive_actuator.reshape(-1)
    cmds = rng.uniform(-robot.MAX_WHEEL_SPEED, robot.MAX_WHEEL_SPEED, (control_steps, drive.size))
    n_sub = env.physics.n_substeps
    t0 = time.perf_counter()
    for k in range(control_steps):
        d.ctrl[drive] = cmds[k]
        for _ in range(n_sub):
            mujoco.mj_step(m, d)
    return control_steps / (time.perf_counter() - t0)


def run(
    scene: str = "soccer-3v2",
    fidelity: str = "planar",
    batch: int = 1024,
    steps: int = 100,
    physics_only: bool = False,
    cpu_steps: int = 2000,
    seed: int = 0,
    overrides: dict | None = None,
) -> BenchResult:
    """Benchmark `steps` steps of `batch` environments; see the module docstring. `overrides`:
    task config fields (e.g. solver_iterations=4, safety_filter="cbf")."""
    if batch < 1 or steps < 1:
        raise ValueError(f"batch and steps must be >= 1, got batch={batch}, steps={steps}")
    env = make(scene, **(overrides or {}))
    if env.scene is None:
        raise ValueError(f"bench measures robot scenes; {scene!r} has no physics")
    if env.config.fidelity != fidelity:
        env = make(scene, **{**(overrides or {}), "fidelity": fidelity})
    keys = jax.random.split(jax.random.key(seed), batch)
    states = jax.jit(jax.vmap(env.reset))(keys)
    n_rob = env.n_robots
    limit = robot.MAX_WHEEL_SPEED
    if physics_only:
        phys = env.physics

        def body(ps, k):
            cmd = jax.random.uniform(k, (batch, n_rob, 2), minval=-limit, maxval=limit)
            return jax.vmap(phys.step)(ps, cmd), None

        @jax.jit
        def loop(ps, key):
            return jax.lax.scan(body, ps, jax.random.split(key, steps))[0]

        args = (states.physics, jax.random.key(seed + 1))
        control_per_call = steps
    else:

        def body(s, k):
            return jax.vmap(env.step)(s, acting.random_actions(env, k, batch)), None

        @jax.jit
        def loop(s, key):
            return jax.lax.scan(body, s, jax.random.split(key, steps))[0]

        args = (states, jax.random.key(seed + 1))
        control_per_call = steps * env.decision_every
    first, dt = time_call(loop, *args)
    control_rate = batch * control_per_call / dt
    env_rate = None if physics_only else batch * steps / dt
    agent_rate = None if env_rate is None else env_rate * int(np.sum(env.agent_robot >= 0))
    d = mujoco.MjData(env.scene.model)
    d.qpos[:] = np.asarray(states.physics.qpos[0])
    mujoco.mj_forward(env.scene.model, d)
    return BenchResult(
        device=_device(),
        scene=scene,
        fidelity=fidelity,
        batch=batch,
        steps=steps,
        n_substeps=env.physics.n_substeps,
        mode="physics" if physics_only else "task",
        compile_s=round(max(first - dt, 0.0), 3),
        control_steps_per_s=round(control_rate, 1),
        physics_steps_per_s=round(control_rate * env.physics.n_substeps, 1),
        env_steps_per_s=None if env_rate is None else round(env_rate, 1),
        agent_steps_per_s=None if agent_rate is None else round(agent_rate, 1),
        cpu_mujoco_control_steps_per_s=round(cpu_mujoco_rate(env, cpu_steps, seed), 1),
        nv=int(env.scene.model.nv),
        ncon=int(jax.eval_shape(lambda: env.physics._data)._impl.contact.dist.shape[0]),
    )


def as_dict(result: BenchResult) -> dict:
    return dataclasses.asdict(result)
