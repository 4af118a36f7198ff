"""Steps per second of the PettingZoo adapter (one env, random actions) against bare eager env.step.

    python eval/bench_pettingzoo.py

Times 300 steps of each task after one compiling step; the adapter's figure includes its resets
(soccer-3v2 at max_steps=6, pursuit-5 at 20, grid-pp-easy at its 20) and per-step host copies.
"""

from __future__ import annotations

import os
import time


def main() -> int:
    from magic_mj.platform import pin_single_core_on_cpu_hosts

    pin_single_core_on_cpu_hosts()
    import jax
    import numpy as np

    if os.environ.get("MAGIC_MJ_JAX_CACHE"):
        jax.config.update("jax_compilation_cache_dir", os.environ["MAGIC_MJ_JAX_CACHE"])
    import magic_mj
    from magic_mj.pettingzoo import MagicMJParallelEnv

    tasks = (
        ("soccer-3v2", {"max_steps": 6}),
        ("pursuit-5", {"kind": "discrete", "max_steps": 20}),
        ("grid-pp-easy", {}),
    )
    for task, overrides in tasks:
        base = magic_mj.make(task, **overrides)
        env = MagicMJParallelEnv(base)
        env.reset(seed=0)
        env.step({a: env.action_space(a).sample() for a in env.agents})  # compile
        t = time.perf_counter()
        for _ in range(300):
            if not env.agents:
                env.reset()
            env.step({a: env.action_space(a).sample() for a in env.agents})
        adapter = 300 / (time.perf_counter() - t)
        dtype = np.int32 if base.action_spec.kind == "discrete" else np.float32
        action = np.zeros((base.n_agents, *base.action_spec.shape), dtype)
        state = base.reset(jax.random.key(0))
        jax.block_until_ready(base.step(state, action))
        t = time.perf_counter()
        for _ in range(300):
            state = base.step(state, action)
        jax.block_until_ready(state.obs)
        raw = 300 / (time.perf_counter() - t)
        print(f"{task}: adapter {adapter:.0f} steps/s (incl. resets), bare eager env.step {raw:.0f} steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
