"""Throughput of the IC3Net grid worlds: env steps/s of `jax.jit(jax.vmap(step))` with auto-reset.

Each task runs `--envs` environments in lockstep for `--steps` steps inside one jitted `lax.scan`:
uniform random actions, and every env whose episode ended is replaced by a fresh `reset` (computed
for all envs and selected with `where`, as a generic auto-reset wrapper does). The first call
(compile + run) is timed apart; the reported rate is the best of `--repeats` timed calls.
env steps/s counts environment transitions; agent steps/s multiplies by the team size.

    python eval/bench_grid.py [--envs 8000] [--steps 100] [--tasks grid-pp-medium ...] [--json]

With --recipe it times whole training updates instead (rollout, loss, gradient and optimiser step
of `magic_mj.learn.train.make_train` for that recipe, what `magic-mj train` runs): `--updates`
updates compiled into one call as the driver chunks them, the first call (compile + run) apart,
then the best of `--repeats` calls; env steps are the steps the updates really hold.

    python eval/bench_grid.py --recipe train/grid-pp-medium-magic.toml [--updates 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp

from magic_mj.tasks import grid_pp, grid_tj

DEFAULT_TASKS = ("grid-pp-medium", "grid-pp-hard", "grid-tj-easy", "grid-tj-medium", "grid-tj-hard")


def make(name: str):
    return (grid_pp if name.startswith("grid-pp-") else grid_tj).make_env(name)


def make_rollout(env, n_envs: int, n_steps: int):
    """(states, key) -> (states, key, episodes ended): n_steps auto-reset steps of n_envs envs."""
    step, reset = jax.vmap(env.step), jax.vmap(env.reset)
    n_actions = env.action_spec.n_actions

    def body(carry, _):
        states, key = carry
        key, k_act, k_reset = jax.random.split(key, 3)
        actions = jax.random.randint(k_act, (n_envs, env.n_agents), 0, n_actions, jnp.int32)
        nxt = step(states, actions)
        fresh = reset(jax.random.split(k_reset, n_envs))
        done = nxt.done

        def pick(a, b):
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        return (jax.tree.map(pick, fresh, nxt), key), done.sum()

    def rollout(states, key):
        (states, key), ended = jax.lax.scan(body, (states, key), None, length=n_steps)
        return states, key, ended.sum()

    return jax.jit(rollout, donate_argnums=0), jax.jit(reset)


def bench(name: str, n_envs: int, n_steps: int, repeats: int) -> dict:
    env = make(name)
    rollout, reset = make_rollout(env, n_envs, n_steps)
    key = jax.random.PRNGKey(0)
    states = reset(jax.random.split(key, n_envs))
    start = time.perf_counter()
    states, key, ended = rollout(states, key)
    jax.block_until_ready(states)
    first = time.perf_counter() - start
    best, episodes = float("inf"), 0
    for _ in range(repeats):
        start = time.perf_counter()
        states, key, ended = rollout(states, key)
        jax.block_until_ready(states)
        best = min(best, time.perf_counter() - start)
        episodes += int(ended)
    rate = n_envs * n_steps / best
    return {
        "task": name,
        "envs": n_envs,
        "steps": n_steps,
        "n_agents": env.n_agents,
        "obs_size": env.obs_size,
        "first_call_s": round(first, 3),
        "best_call_s": round(best, 4),
        "env_steps_per_s": round(rate),
        "agent_steps_per_s": round(rate * env.n_agents),
        "episodes_ended_per_call": episodes / max(repeats, 1),
    }


def bench_recipe(path: str, n_updates: int, repeats: int) -> dict:
    """Training throughput of a recipe (see the module docstring)."""
    from magic_mj import runs
    from magic_mj.learn.train import make_train

    recipe = runs.load_recipe(path)
    env = runs.build_env(recipe)
    fns = make_train(recipe.train, env, runs.build_policy(recipe, env))
    state = jax.jit(fns.init)(jax.random.key(recipe.train.seed))
    chunk = jax.jit(lambda s: jax.lax.scan(lambda c, _: fns.update(c), s, None, length=n_updates))
    start = time.perf_counter()
    state, metrics = jax.block_until_ready(chunk(state))
    first = time.perf_counter() - start
    best, steps = float("inf"), 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics = jax.block_until_ready(chunk(state))
        dt = time.perf_counter() - start
        if dt < best:
            best, steps = dt, float(metrics["batch_env_steps"].sum())
    return {
        "recipe": path,
        "task": recipe.task,
        "method": recipe.method,
        "num_envs": recipe.train.num_envs,
        "rollout_len": recipe.train.rollout_len,
        "cut": recipe.train.cut,
        "updates_per_call": n_updates,
        "first_call_s": round(first, 3),
        "best_call_s": round(best, 4),
        "env_steps_per_update": round(steps / n_updates),
        "env_steps_per_s": round(steps / best),
        "agent_steps_per_s": round(steps / best * env.n_agents),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=8000, help="environments stepped in lockstep")
    parser.add_argument("--steps", type=int, default=100, help="steps per timed call")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls after the first")
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    parser.add_argument("--json", action="store_true", help="print one JSON object per task")
    parser.add_argument(
        "--recipe", help="time training updates of this recipe TOML instead of bare env steps"
    )
    parser.add_argument("--updates", type=int, default=3, help="--recipe: updates per timed call")
    args = parser.parse_args(argv)
    device = jax.devices()[0]
    header = {"backend": jax.default_backend(), "device": device.device_kind, "host": platform.node()}
    if not args.json:
        print(f"backend {header['backend']} ({header['device']}), jax {jax.__version__}")
    if args.recipe:
        r = bench_recipe(args.recipe, args.updates, args.repeats)
        print(json.dumps({**header, **r}) if args.json else
              f"{r['recipe']}: {r['env_steps_per_s']:,d} env steps/s ({r['env_steps_per_update']:,d} per update, "
              f"best {r['best_call_s']:.2f} s for {args.updates} updates; first call {r['first_call_s']:.1f} s)")  # fmt: skip
        return
    for name in args.tasks:
        result = bench(name, args.envs, args.steps, args.repeats)
        if args.json:
            print(json.dumps({**header, **result}))
        else:
            print(
                f"{name:15s} envs {result['envs']:6d}  {result['env_steps_per_s']:>12,d} env steps/s  "
                f"{result['agent_steps_per_s']:>13,d} agent steps/s  "
                f"(first call {result['first_call_s']:.1f} s, best {result['best_call_s']:.3f} s "
                f"for {args.steps} steps)"
            )


if __name__ == "__main__":
    main()
