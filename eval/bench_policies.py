"""Speed of every policy: jit-compiled forward and forward + backward, vmapped over environments.

For each method (PP-medium-like settings for all: MAGIC's `pp_medium` preset, the baselines'
defaults as in the reference scripts, hidden size --hid), one decision step of --envs
environments x --agents agents (obs size --obs, --actions discrete actions) is timed:

- forward: `jit(vmap(policy.apply))` (action distribution, values, graphs, next carry);
- forward_backward: `jit(grad(loss))`, loss = a REINFORCE-style surrogate through apply:
  -sum(A * log pi(a)) - sum(A * comm_logp) + 0.01 * sum(V^2) with fixed random actions and advantages.

Timing: the compile (lower + compile) is timed apart; then --warmup untimed calls, then the median
of --repeats calls, each ended by `block_until_ready`. per_agent_step_ns = median / (envs * agents).
Prints a table and the GA-Comm / MAGIC ratio (the thesis reports GA-Comm takes 2-4x MAGIC's
training time), and writes JSON with --json.

    python eval/bench_policies.py                       # 8192 envs x 5 agents, all methods
    python eval/bench_policies.py --envs 64 --repeats 3 --json /tmp/bench.json   # a quick CPU run
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import jax
import jax.numpy as jnp

from magic_mj.policies import METHODS, count_params, heads, make_policy
from magic_mj.spaces import discrete


def build(method: str, n_envs: int, n_agents: int, obs_size: int, n_actions: int, hid: int, seed: int = 0):
    """(policy, params, batch, forward, loss_grad) for one method."""
    spec = discrete(n_actions)
    policy = make_policy(method, obs_size=obs_size, action_spec=spec, hid_size=hid)
    k_init, k_obs, k_act, k_adv, k_pol = jax.random.split(jax.random.key(seed), 5)
    params = policy.init(k_init, n_agents)
    carry0 = policy.initial_carry(n_agents)
    batch = {
        "obs": jax.random.normal(k_obs, (n_envs, n_agents, obs_size), jnp.float32),
        "alive": jnp.ones((n_envs, n_agents), jnp.float32),
        "carry": jax.tree.map(lambda x: jnp.broadcast_to(x, (n_envs, *x.shape)), carry0),
        "keys": jax.random.split(k_pol, n_envs),
        "actions": jax.random.randint(k_act, (n_envs, n_agents), 0, n_actions, jnp.int32),
        "adv": jax.random.normal(k_adv, (n_envs, n_agents), jnp.float32),
    }
    step = jax.vmap(lambda p, o, a, c, k: policy.apply(p, o, a, c, k), in_axes=(None, 0, 0, 0, 0))

    def forward(p, b):
        return step(p, b["obs"], b["alive"], b["carry"], b["keys"])

    def loss(p, b):
        out, _ = forward(p, b)
        logp = jax.vmap(lambda d, a: heads.log_prob(spec, d, a))(out.dist, b["actions"])
        surrogate = -(b["adv"] * (logp + out.comm_logp) * b["alive"]).sum()
        return surrogate + 0.01 * (out.value**2 * b["alive"]).sum()

    return policy, params, batch, jax.jit(forward), jax.jit(jax.grad(loss))


def time_fn(fn, args, warmup: int, repeats: int) -> dict:
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    for _ in range(warmup):
        jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return {
        "compile_s": compile_s,
        "median_s": statistics.median(times),
        "min_s": min(times),
        "times_s": times,
    }


def bench(args) -> dict:
    results = {}
    for method in args.methods:
        policy, params, batch, forward, grad = build(
            method, args.envs, args.agents, args.obs, args.actions, args.hid
        )
        steps = args.envs * args.agents
        row = {"params": count_params(params), "n_rounds": policy.n_rounds}
        for name, fn in (("forward", forward), ("forward_backward", grad)):
            t = time_fn(fn, (params, batch), args.warmup, args.repeats)
            t["per_agent_step_ns"] = t["median_s"] / steps * 1e9
            row[name] = t
        results[method] = row
        print(
            f"  {method:8s} fwd {row['forward']['per_agent_step_ns']:9.1f} ns  fwd+bwd "
            f"{row['forward_backward']['per_agent_step_ns']:9.1f} ns  (compile {row['forward']['compile_s']:.1f}"
            f" + {row['forward_backward']['compile_s']:.1f} s)",
            file=sys.stderr,
            flush=True,
        )
    ratio = {}
    if "magic" in results and "gacomm" in results:
        for name in ("forward", "forward_backward"):
            ratio[name] = results["gacomm"][name]["median_s"] / results["magic"][name]["median_s"]
    dev = jax.devices()[0]
    return {
        "device": getattr(dev, "device_kind", str(dev)),
        "platform": dev.platform,
        "jax": jax.__version__,
        "host": platform.node(),
        "envs": args.envs,
        "agents": args.agents,
        "obs_size": args.obs,
        "n_actions": args.actions,
        "hid_size": args.hid,
        "warmup": args.warmup,
        "repeats": args.repeats,
        "results": results,
        "gacomm_over_magic": ratio,
    }


def table(report: dict) -> str:
    lines = [
        f"device {report['device']} ({report['platform']}), {report['envs']} envs x {report['agents']} agents, "
        f"obs {report['obs_size']}, {report['n_actions']} actions, hid {report['hid_size']}; "
        f"median of {report['repeats']}",
        f"{'method':9s} {'params':>10s} {'fwd ns/agent-step':>18s} {'fwd+bwd ns/agent-step':>22s} "
        f"{'fwd ms':>9s} {'fwd+bwd ms':>11s} {'compile s':>12s}",
    ]
    for m, r in report["results"].items():
        f, g = r["forward"], r["forward_backward"]
        lines.append(
            f"{m:9s} {r['params']:>10,d} {f['per_agent_step_ns']:>18.1f} {g['per_agent_step_ns']:>22.1f} "
            f"{f['median_s'] * 1e3:>9.2f} {g['median_s'] * 1e3:>11.2f} {f['compile_s']:>5.1f}+{g['compile_s']:<5.1f}"
        )
    for name, v in report["gacomm_over_magic"].items():
        lines.append(f"GA-Comm / MAGIC ({name}): {v:.2f}x   (thesis: GA-Comm trains 2-4x slower than MAGIC)")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--envs", type=int, default=8192, help="environments per step (vmapped), default 8192")
    ap.add_argument("--agents", type=int, default=5, help="agents per environment, default 5 (PP-medium)")
    ap.add_argument("--obs", type=int, default=936, help="observation size, default 936 (PP-medium)")
    ap.add_argument("--actions", type=int, default=5, help="discrete actions, default 5")
    ap.add_argument("--hid", type=int, default=128, help="hidden size of every method, default 128")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="methods to time")
    ap.add_argument("--warmup", type=int, default=2, help="untimed calls after compiling, default 2")
    ap.add_argument("--repeats", type=int, default=10, help="timed calls (median reported), default 10")
    ap.add_argument("--json", metavar="PATH", help="also write the report as JSON to PATH")
    args = ap.parse_args(argv)
    for name in ("envs", "agents", "obs", "actions", "hid", "repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1")
    if args.actions < 2:
        ap.error("--actions must be >= 2")
    report = bench(args)
    print(table(report))
    print(json.dumps(report))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)
    return report


if __name__ == "__main__":
    main()
