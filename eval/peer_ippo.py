"""Train JaxMARL's IPPO (its own code: eval/jaxmarl_ippo/ippo_ff.py) on a magic_mj task through the
JaxMARL adapter, and write its learning curve in the same units as `magic-mj train`.

    python eval/peer_ippo.py --recipe train/pursuit-5-nocomm-ppo.toml --seeds 0 1 \
        --total-steps 150000 --out /tmp/peer/ippo-pursuit-5

The task and its overrides come from the recipe (so IPPO sees exactly the env our PPO trains on);
the hyperparameters are JaxMARL's own defaults (eval/jaxmarl_ippo/ippo_ff_mpe.yaml: 16 envs x 128
steps per update, 4 epochs x 4 minibatches, lr 2.5e-4 annealed, GAE 0.95, clip 0.2, entropy 0.01,
64-64 tanh MLP actor and critic), `--set KEY=VALUE` overrides one. Needs `pip install -e ".[jaxmarl]"`.

Per seed it writes <out>/s<seed>/metrics.csv (update, env_steps, success, steps_taken, return,
episodes, entropy, ...) and <out>/s<seed>/summary.json (compile and train seconds, env steps/s).
`success`, `steps_taken` and `return` are the env's own episode metrics averaged over the episodes
that ended during the update's rollout, as `magic-mj train` logs them.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import pathlib
import platform
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
EPISODE_METRICS = ("success", "steps_taken", "return")
LOSS_METRICS = ("total_loss", "actor_loss", "critic_loss", "entropy")


def load_ippo():
    """The vendored JaxMARL IPPO module (eval/jaxmarl_ippo/ippo_ff.py)."""
    spec = importlib.util.spec_from_file_location("jaxmarl_ippo_ff", HERE / "jaxmarl_ippo" / "ippo_ff.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def default_config() -> dict:
    """JaxMARL's ippo_ff_mpe.yaml, minus the env and logging keys the driver replaces."""
    import yaml

    cfg = yaml.safe_load((HERE / "jaxmarl_ippo" / "ippo_ff_mpe.yaml").read_text())
    for k in ("ENV_NAME", "ENV_KWARGS", "SEED", "NUM_SEEDS", "ENTITY", "PROJECT", "WANDB_MODE"):
        cfg.pop(k, None)
    return cfg


def parse_sets(items: list[str], config: dict) -> dict:
    """KEY=VALUE overrides of `config` (values parsed as YAML scalars); unknown keys are errors."""
    import yaml

    out = dict(config)
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in config:
            raise SystemExit(
                f"peer_ippo: --set {item!r}: expected KEY=VALUE with KEY one of {sorted(config)}"
            )
        out[key] = yaml.safe_load(value)
    return out


def curve(metrics: dict[str, np.ndarray], steps_per_update: int) -> list[dict[str, float]]:
    """Rows per update from the scan's per-update means of the infos and losses.

    The infos' `episode/<m>` are the metric where an episode ended and 0 elsewhere, and
    `returned_episode` is 1 where one ended, all averaged over the same [steps, actors] grid, so
    their ratio is the mean over the episodes that ended in the update.
    """
    ended = np.asarray(metrics["returned_episode"], np.float64)
    rows = []
    for u in range(ended.shape[0]):
        row = {"update": u + 1, "env_steps": (u + 1) * steps_per_update}
        row["episodes"] = ended[u] * steps_per_update  # each ended episode is 1 in num_agents actor slots
        for m in EPISODE_METRICS:
            v = float(metrics[f"episode/{m}"][u])
            row[m] = v / ended[u] if ended[u] > 0 else math.nan
        for m in LOSS_METRICS:
            row[m] = float(metrics[m][u])
        rows.append(row)
    return rows


def compile_train(env, config: dict):
    """JaxMARL's IPPO `train(rng)` on the MultiAgentEnv `env`, compiled once for every seed:
    (compiled train, its config with the derived NUM_UPDATES etc., compile seconds)."""
    import jax

    ippo = load_ippo()
    cfg = {**config, "ENV": env}
    train = jax.jit(ippo.make_train(cfg))
    t0 = time.perf_counter()
    compiled = train.lower(jax.random.PRNGKey(0)).compile()
    return compiled, cfg, time.perf_counter() - t0


def train_seed(compiled, cfg: dict, seed: int) -> tuple[list[dict[str, float]], dict[str, float]]:
    """One IPPO run of the compiled `train`: (curve rows, timing)."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(jax.random.PRNGKey(seed)))
    train_s = time.perf_counter() - t0
    steps_per_update = cfg["NUM_ENVS"] * cfg["NUM_STEPS"]
    rows = curve(jax.device_get(out["metrics"]), steps_per_update)
    env_steps = cfg["NUM_UPDATES"] * steps_per_update
    return rows, {"train_s": train_s, "env_steps": env_steps, "env_sps": env_steps / train_s}


def write_run(out: pathlib.Path, rows: list[dict[str, float]], summary: dict) -> None:
    from magic_mj.learn.checkpoint import atomic_write_text

    out.mkdir(parents=True, exist_ok=True)
    lines = [",".join(rows[0])]
    lines += [",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in r.values()) for r in rows]
    atomic_write_text(out / "metrics.csv", "\n".join(lines) + "\n")
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")


def machine() -> str:
    import jax

    dev = jax.devices()[0]
    return f"{platform.node()}: {os.cpu_count()} CPUs, jax {jax.__version__} on {dev.platform} ({dev.device_kind})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--recipe", required=True, help="train/*.toml whose task and task_overrides IPPO trains on"
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument(
        "--total-steps", type=int, required=True, help="env steps per run (decision steps x envs)"
    )
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override a JaxMARL config key")
    args = ap.parse_args(argv)

    from magic_mj.platform import pin_single_core_on_cpu_hosts

    pin_single_core_on_cpu_hosts()
    import jax

    if os.environ.get("MAGIC_MJ_JAX_CACHE"):  # the persistent compilation cache magic-mj uses
        jax.config.update("jax_compilation_cache_dir", os.environ["MAGIC_MJ_JAX_CACHE"])
    from magic_mj import runs
    from magic_mj.jaxmarl import MagicMJEnv

    recipe = runs.load_recipe(args.recipe)
    config = parse_sets(args.set, {**default_config(), "TOTAL_TIMESTEPS": args.total_steps})
    env = MagicMJEnv(runs.build_env(recipe))
    compiled, cfg, compile_s = compile_train(env, config)
    for seed in args.seeds:
        rows, timing = train_seed(compiled, cfg, seed)
        timing["compile_s"] = compile_s
        tail = rows[-max(1, len(rows) // 10) :]
        final = {m: float(np.nanmean([r[m] for r in tail])) for m in EPISODE_METRICS}
        summary = {
            "learner": "jaxmarl-ippo-ff", "task": recipe.task, "task_overrides": dict(recipe.task_overrides),
            "seed": seed, **timing, "final_last_10pct_updates": final,
            "config": {k: v for k, v in cfg.items() if k != "ENV"},
            "machine": machine(),
        }  # fmt: skip
        write_run(pathlib.Path(args.out) / f"s{seed}", rows, summary)
        print(f"peer_ippo: {recipe.task} seed {seed}: {timing['env_steps']} env steps in {timing['train_s']:.0f} s "
              f"(+{timing['compile_s']:.0f} s compile), final success {final['success']:.3f}, return {final['return']:.3f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
