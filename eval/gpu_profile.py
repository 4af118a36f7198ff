"""Where a soccer training step's time goes on one GPU, before and after the rollout speed-ups.

    python eval/gpu_profile.py --out profile.jsonl --budget 400 [--only physics,task,rollout,update]

Every row is one configuration, timed after its compile (median of 3 calls) and appended to --out
as soon as it is measured, so a call cut short keeps what it finished. Variants:

- before: the settings of main aed4e8d: Newton solver (4 iterations, 8 line-search), time-outs
  bootstrapped by a second policy pass under `lax.cond`, the barrier's QP loops not unrolled;
- after: the planar solver default (`scene.DEFAULT_SOLVER`, 2 iterations and 4 line-search
  steps), time-outs terminal (the soccer observation carries the time fraction), the barrier's
  loops unrolled on a GPU (`safety.LOOP_UNROLL`);
- one-iteration: "after" at 1 Newton iteration (no solver `while_loop`; docs/physics.md says why
  it is not the default).

Stages (each at 256 / 4,096 / 8,192 envs where the budget allows):
physics: physics-only control steps/s (random wheel commands, no task);
task: env steps/s of the cbf-refund task (barrier on) with random discrete actions;
parts: at 256 envs, ms per env step of the env step without the barrier, with it, and of the
  MAGIC policy's forward pass alone;
rollout: ms per env step of the training rollout (policy + env, 32 steps);
update: one whole PPO update (rollout 32, 4 epochs x 4 minibatches): s and env steps/s.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

from magic_mj import acting, bench, runs
from magic_mj.learn import rollout as rollout_lib
from magic_mj.learn import train as train_lib
from magic_mj.robotarium import safety

RECIPE = "train/soccer-3v2-magic-ppo-cbf-refund.toml"
VARIANTS = {
    "before": dict(solver_iterations=4, solver_ls_iterations=8, truncation="bootstrap", unroll=1),
    "after": dict(solver_iterations=None, solver_ls_iterations=None, truncation="terminal", unroll=None),
    "one-iteration": dict(solver_iterations=1, solver_ls_iterations=4, truncation="terminal", unroll=None),
}


def _experiment(variant: str, num_envs: int, task_extra=None, **train):
    v = VARIANTS[variant]
    safety.LOOP_UNROLL = v["unroll"]
    d = runs.load_recipe_dict(RECIPE)
    task = {**d.get("task_overrides", {}), **(task_extra or {})}
    for k in ("solver_iterations", "solver_ls_iterations"):
        if v[k] is not None:
            task[k] = v[k]
    d["task_overrides"] = task
    d["train"] = {**d["train"], "num_envs": num_envs, "truncation": v["truncation"], **train}
    return runs.assemble(runs.Recipe.from_dict(d))


def physics(variant, batch, steps=40):
    v = VARIANTS[variant]
    kw = {k: v[k] for k in ("solver_iterations", "solver_ls_iterations") if v[k] is not None}
    r = bench.run("soccer-3v2", "planar", batch, steps, physics_only=True, cpu_steps=200, overrides=kw)
    return {"control_steps_per_s": r.control_steps_per_s, "compile_s": r.compile_s}


def _env_steps(env, batch, steps) -> tuple[float, float]:
    """(compile + first call s, median s) of `steps` batched env steps with random actions."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))

    @jax.jit
    def loop(s, key):
        def body(s, k):
            return jax.vmap(env.step)(s, acting.random_actions(env, k, batch)), None

        return jax.lax.scan(body, s, jax.random.split(key, steps))[0]

    return bench.time_call(loop, states, jax.random.key(1))


def task(variant, batch, steps=20):
    first, dt = _env_steps(_experiment(variant, batch).env, batch, steps)
    return {
        "env_steps_per_s": batch * steps / dt,
        "ms_per_env_step": 1e3 * dt / steps,
        "compile_s": first - dt,
    }


def parts(variant, batch=256, steps=20):
    """ms per env step of: the env step without the barrier, with it, and the policy forward."""
    out = {}
    for name, filt in (("env_no_barrier", "none"), ("env_barrier", "cbf")):
        _, dt = _env_steps(_experiment(variant, batch, {"safety_filter": filt}).env, batch, steps)
        out[f"{name}_ms"] = 1e3 * dt / steps
    exp = _experiment(variant, batch)
    env, policy = exp.env, exp.policy
    params = policy.init(jax.random.key(0), env.n_agents)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    carry0 = acting.initial_carry(policy, env.n_agents, batch)

    @jax.jit
    def pol(carry, key):
        def body(c, k):
            o, c = acting.policy_step(policy, params, states.obs, states.alive, c, jax.random.split(k, batch))
            return c, o.value.sum()

        return jax.lax.scan(body, carry, jax.random.split(key, steps))

    _, dt = bench.time_call(pol, carry0, jax.random.key(2))
    out["policy_forward_ms"] = 1e3 * dt / steps
    return out


def rollout(variant, batch, steps=32):
    exp = _experiment(variant, batch)
    env, policy = exp.env, exp.policy
    cfg = exp.recipe.train
    params = policy.init(jax.random.key(0), env.n_agents)
    rs = jax.jit(lambda k: rollout_lib.init_rollout_state(env, policy, k, batch, cfg.pool_size))(
        jax.random.key(0)
    )
    fn = jax.jit(lambda rs, k: rollout_lib.rollout(env, policy, params, rs, k, steps,
                                                   bootstrap_truncation=cfg.resolved_truncation == "bootstrap")[1].reward)  # fmt: skip
    first, dt = bench.time_call(fn, rs, jax.random.key(1))
    return {
        "ms_per_env_step": 1e3 * dt / steps,
        "env_steps_per_s": batch * steps / dt,
        "compile_s": first - dt,
    }


def update(variant, batch, updates=3):
    exp = _experiment(variant, batch, rollout_len=32)
    cfg = exp.recipe.train
    fns = train_lib.make_train(cfg, exp.env, exp.policy, link_mask_fn=exp.link_mask_fn)
    state = jax.jit(fns.init)(jax.random.key(0))
    step = jax.jit(
        lambda s: jax.lax.scan(lambda c, _: fns.update(c), s, None, length=updates), donate_argnums=0
    )
    t0 = time.perf_counter()
    state, m = step(state)
    jax.block_until_ready(m)
    first = time.perf_counter() - t0
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        state, m = step(state)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times)) / updates
    return {
        "s_per_update": dt,
        "env_steps_per_s": cfg.steps_per_update / dt,
        "compile_s": first - dt * updates,
    }


STAGES = {"physics": physics, "task": task, "parts": parts, "rollout": rollout, "update": update}
PLAN = [
    ("physics", "before", 8192),
    ("physics", "after", 8192),
    ("physics", "after", 256),
    ("physics", "after", 4096),
    ("physics", "before", 256),
    ("task", "before", 8192),
    ("task", "after", 8192),
    ("rollout", "before", 256),
    ("rollout", "after", 256),
    ("parts", "after", 256),
    ("parts", "before", 256),
    ("update", "after", 8192),
    ("update", "before", 8192),
    ("task", "after", 256),
    ("task", "before", 256),
    ("task", "after", 4096),
    ("rollout", "after", 4096),
    ("rollout", "after", 8192),
    ("rollout", "before", 8192),
    ("update", "after", 256),
    ("update", "after", 4096),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="profile.jsonl")
    ap.add_argument("--budget", type=float, default=400.0, help="seconds after which no new row starts")
    ap.add_argument("--only", default="", help="comma-separated stages to run (default: all)")
    ap.add_argument("--batch", type=int, default=None, help="every row at this batch (smoke tests)")
    ap.add_argument("--variants", default="", help="comma-separated variants to run (default: all)")
    args = ap.parse_args(argv)
    only = set(filter(None, args.only.split(",")))
    unknown = only - set(STAGES)
    if unknown:
        ap.error(f"unknown stages {sorted(unknown)}; choose from {sorted(STAGES)}")
    variants = set(filter(None, args.variants.split(",")))
    if variants - set(VARIANTS):
        ap.error(f"unknown variants {sorted(variants - set(VARIANTS))}; choose from {sorted(VARIANTS)}")
    t0 = time.time()
    device = str(jax.devices()[0].device_kind)
    failed = 0
    for stage, variant, batch in PLAN:
        if (only and stage not in only) or (variants and variant not in variants):
            continue
        if time.time() - t0 > args.budget:
            print(f"budget reached; skipping {stage} {variant} {batch}", flush=True)
            continue
        batch = args.batch or batch
        row = {"stage": stage, "variant": variant, "batch": batch, "device": device}
        try:
            row.update(STAGES[stage](variant, batch))
        except Exception as e:  # a failed row is recorded and fails the run
            row["error"] = f"{type(e).__name__}: {e}"
            failed += 1
        row = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
        print(json.dumps(row), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
