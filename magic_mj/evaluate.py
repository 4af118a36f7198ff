"""Evaluation: run episodes, aggregate metrics with the marl-eval protocol, write marl-eval JSON.

- `run_episodes(env, actor, n_episodes)` runs batched episodes to their end and returns every
  episode's metrics (the env's `metrics` at its final step) plus communication statistics.
- `iqm` / `bootstrap_ci`: interquartile mean and stratified-bootstrap 95% confidence intervals over
  episodes within seeds (seeds are the strata), as rliable / marl-eval compute them
  (shared/research/marl.md 3.3).
- `marl_eval_json`: the marl-eval layout {env: {task: {algo: {run_k: {step_0: {...},
  absolute_metrics: {...}}}}}}.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj.actors import Actor
from magic_mj.tasks.base import Env


@dataclasses.dataclass
class EpisodeResults:
    metrics: dict[str, np.ndarray]
    """metric name -> [n_episodes] values at each episode's end."""
    density: np.ndarray
    """[n_episodes, rounds] mean communication-graph density over the episode's steps."""
    graphs: np.ndarray | None = None
    """[n_episodes, T, rounds, n, n] per-step graphs (record=True), zeros after the end."""
    alive: np.ndarray | None = None
    """[n_episodes, T, n] alive masks (record=True)."""
    qpos: np.ndarray | None = None
    """[n_episodes, T_control, nq] per-control-step qpos (record=True, robot tasks)."""
    lengths: np.ndarray | None = None
    """[n_episodes] decision steps of each episode."""
    extras: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Per-step task extras when recording, e.g. "first_arrival" / "ball_touched" [n_episodes, T]."""


def graph_density(graphs: jax.Array, alive: jax.Array) -> jax.Array:
    """graphs [..., R, n, n], alive [..., n] -> [..., R] share of possible directed edges between
    distinct alive agents that are present (1 = complete graph)."""
    a = alive.astype(jnp.float32)
    pair = a[..., :, None] * a[..., None, :] * (1 - jnp.eye(a.shape[-1]))
    n_pairs = jnp.maximum(jnp.sum(pair, axis=(-1, -2)), 1.0)
    return jnp.sum(graphs * pair[..., None, :, :], axis=(-1, -2)) / n_pairs[..., None]


def run_episodes(
    env: Env,
    actor: Actor,
    n_episodes: int,
    batch: int | None = None,
    seed: int = 0,
    record: bool = False,
    progress: bool = False,
) -> EpisodeResults:
    """Run `n_episodes` full episodes, `batch` at a time, and collect their metrics.

    Each wave resets `batch` envs and steps them `env.max_steps` decisions; an env that finishes
    early is frozen (its metrics are those of its last step), so every episode counts exactly once.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    batch = min(n_episodes, batch or 256)
    waves = math.ceil(n_episodes / batch)
    rounds = max(actor.n_rounds, 1)
    T = env.max_steps
    traced_qpos = record and hasattr(env, "step_with_trace")

    def wave(key):
        k_reset, k_run = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(k_reset, batch))
        carry = actor.init(batch)

        def body(c, k):
            states, carry, finished, dens_sum, steps = c
            action, carry, info = actor.act(carry, states, k)
            if traced_qpos:
                new, qpos = jax.vmap(env.step_with_trace)(states, action)
            else:
                new, qpos = jax.vmap(env._step)(states, action), None
            graphs = info.get("graphs", jnp.zeros((batch, rounds, env.n_agents, env.n_agents)))
            live = ~finished
            dens = graph_density(graphs, states.alive)
            dens_sum = dens_sum + dens * live[:, None]
            steps = steps + live
            keep = finished
            new = jax.tree.map(lambda old, nw: jnp.where(keep.reshape((-1,) + (1,) * (nw.ndim - 1)), old, nw), states, new)
            finished = finished | new.done
            out = {}
            if record:
                out = {"graphs": graphs * live[:, None, None, None], "alive": states.alive & live[:, None]}
                if qpos is not None:
                    out["qpos"] = jnp.where(live[:, None, None], qpos, new.physics.qpos[:, None])
                for name in ("first_arrival", "ball_touched", "n_arrived"):
                    if name in new.metrics:
                        out[name] = new.metrics[name]
                if hasattr(env, "prey_position"):
                    out["prey"] = jax.vmap(env.prey_position)(new)
            return (new, carry, finished, dens_sum, steps), out

        init = (states, carry, jnp.zeros(batch, bool), jnp.zeros((batch, rounds)), jnp.zeros(batch))
        (states, _, finished, dens_sum, steps), trace = jax.lax.scan(body, init, jax.random.split(k_run, T))
        density = dens_sum / jnp.maximum(steps, 1)[:, None]
        return states.metrics, density, steps, trace

    wave = jax.jit(wave)
    keys = jax.random.split(jax.random.key(seed), waves)
    parts = []
    iterator = range(waves)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc=f"eval {env.name}", unit="wave")
    for w in iterator:
        parts.append(jax.device_get(wave(keys[w])))
    metrics = {k: np.concatenate([p[0][k] for p in parts])[:n_episodes] for k in parts[0][0]}
    density = np.concatenate([p[1] for p in parts])[:n_episodes]
    lengths = np.concatenate([p[2] for p in parts])[:n_episodes]
    res = EpisodeResults(metrics=metrics, density=density, lengths=lengths)
    if record:
        def cat(name):
            return np.concatenate([np.swapaxes(p[3][name], 0, 1) for p in parts])[:n_episodes]

        res.graphs = cat("graphs")
        res.alive = cat("alive")
        if traced_qpos:
            q = cat("qpos")  # [E, T, decision_every, nq]
            res.qpos = q.reshape(q.shape[0], -1, q.shape[-1])
        for name in parts[0][3]:
            if name not in ("graphs", "alive", "qpos"):
                res.extras[name] = cat(name)
    return res


# --- statistics: the marl-eval / rliable protocol ------------------------------------------------


def iqm(x) -> float:
    """Interquartile mean: the mean of the middle 50% of the values (rliable's definition, a
    25%-trimmed mean)."""
    x = np.sort(np.asarray(x, np.float64).ravel())
    n = x.size
    if n == 0:
        return float("nan")
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    if hi <= lo:
        return float(x.mean())
    return float(x[lo:hi].mean())


def bootstrap_ci(
    values_per_seed: list[np.ndarray], stat=iqm, reps: int = 2000, alpha: float = 0.05, seed: int = 0
) -> tuple[float, float, float]:
    """(point estimate, low, high): a stratified bootstrap over seeds (strata) and episodes within
    each seed, percentile interval at 1 - alpha. With one seed it is a plain episode bootstrap."""
    rng = np.random.default_rng(seed)
    strata = [np.asarray(v, np.float64).ravel() for v in values_per_seed if np.size(v)]
    if not strata:
        return float("nan"), float("nan"), float("nan")
    point = stat(np.concatenate(strata))
    boots = np.empty(reps)
    n_s = len(strata)
    for r in range(reps):
        picks = rng.integers(0, n_s, n_s) if n_s > 1 else [0]
        sample = [strata[i][rng.integers(0, strata[i].size, strata[i].size)] for i in picks]
        boots[r] = stat(np.concatenate(sample))
    lo, hi = np.quantile(boots, [alpha / 2, 1 - alpha / 2])
    return float(point), float(lo), float(hi)


def summarize(values_per_seed: list[np.ndarray], reps: int = 2000) -> dict[str, float]:
    """mean, standard error over seeds (or episodes with one seed), IQM and its 95% CI."""
    allv = np.concatenate([np.asarray(v, np.float64).ravel() for v in values_per_seed])
    per_seed = np.array([np.mean(v) for v in values_per_seed])
    if len(per_seed) > 1:
        se = float(per_seed.std(ddof=1) / math.sqrt(len(per_seed)))
    else:
        se = float(allv.std(ddof=1) / math.sqrt(max(allv.size, 1))) if allv.size > 1 else 0.0
    point, lo, hi = bootstrap_ci(values_per_seed, reps=reps)
    return {"mean": float(allv.mean()), "se": se, "iqm": point, "iqm_ci_low": lo, "iqm_ci_high": hi, "n": int(allv.size)}


def feasibility_rates(metrics: dict[str, np.ndarray]) -> dict[str, float]:
    """Rates over all control steps and episodes of the Robotarium's three checks (learner robots)."""
    total = float(metrics["control_steps"].sum())
    out = {}
    for k in ("boundary", "collision", "wheel_limit", "any"):
        v = metrics[f"feas/{k}_steps"]
        out[f"{k}_step_rate"] = float(v.sum() / max(total, 1.0))
        out[f"{k}_episode_rate"] = float(np.mean(v > 0))
    out["clean_step_rate"] = 1.0 - out["any_step_rate"]
    return out


def marl_eval_json(env_name: str, task: str, algo: str, runs: dict[int, dict[str, np.ndarray]], step_count: int = 0) -> dict[str, Any]:
    """The marl-eval JSON for one task and algorithm; `runs` maps seed -> metric -> values."""
    if "," in algo:
        raise ValueError(f"marl-eval algorithm names cannot contain commas: {algo!r}")
    body = {}
    for seed, metrics in runs.items():
        lists = {k: np.asarray(v, np.float64).ravel().tolist() for k, v in metrics.items()}
        body[f"run_{seed}"] = {
            "step_0": {"step_count": int(step_count), **lists},
            "absolute_metrics": lists,
        }
    return {env_name: {task: {algo: body}}}


# --- the `magic-mj eval` command -------------------------------------------------------------------

HEADLINE = ("success", "steps_taken", "return")


def _evaluate_actor(env, actor, episodes: int, seeds: int, batch: int) -> dict[str, Any]:
    per_seed = [run_episodes(env, actor, episodes, batch=batch, seed=1000 + s) for s in range(seeds)]
    out: dict[str, Any] = {"episodes": episodes * seeds, "seeds": seeds}
    for name in HEADLINE:
        if name in per_seed[0].metrics:
            out[name] = summarize([r.metrics[name] for r in per_seed])
    allm = {k: np.concatenate([r.metrics[k] for r in per_seed]) for k in per_seed[0].metrics}
    if "control_steps" in allm:
        out["feasibility"] = feasibility_rates(allm)
    dens = np.concatenate([r.density for r in per_seed])
    if actor.n_rounds:
        out["graph_density"] = [float(x) for x in dens.mean(axis=0)]
    out["other_metrics"] = {k: float(v.mean()) for k, v in allm.items() if k not in HEADLINE and not k.startswith("feas/")}
    out["_per_seed"] = {s: {k: r.metrics[k] for k in HEADLINE if k in r.metrics} for s, r in enumerate(per_seed)}
    return out


def evaluate_run(
    run: str | None = None,
    policy: str = "run",
    task: str | None = None,
    episodes: int = 200,
    seeds: int = 1,
    mode: str = "both",
    batch: int = 256,
    out: str | None = None,
    task_overrides: dict | None = None,
) -> dict[str, Any]:
    """Evaluate a run directory (or the scripted/random baseline of `task`); see `magic-mj eval`."""
    import json
    import pathlib

    from magic_mj import runs
    from magic_mj.learn import checkpoint as ckpt_lib

    if episodes < 1 or seeds < 1:
        raise ValueError("episodes and seeds must be >= 1")
    if mode not in ("both", "deterministic", "stochastic"):
        raise ValueError(f"unknown mode {mode!r}; choose both, deterministic or stochastic")
    if out is not None:
        ckpt_lib.ensure_writable_dir(pathlib.Path(out).parent if pathlib.Path(out).suffix else out)
    env, algo, make_actor = runs.policy_source(policy, run, task, **(task_overrides or {}))
    if policy == "run":
        modes = ("deterministic", "stochastic") if mode == "both" else (mode,)
    else:
        modes = (policy,)  # a baseline has one behaviour, reported under its name
    result: dict[str, Any] = {m: _evaluate_actor(env, make_actor(m == "deterministic"), episodes, seeds, batch) for m in modes}
    per_seed = {m: r.pop("_per_seed") for m, r in result.items()}
    summary = {"task": env.name, "algo": algo, "run": run, "results": result}
    if out is not None:
        path = pathlib.Path(out)
        if not path.suffix:
            path = path / "eval.json"
        ckpt_lib.atomic_write_text(path, json.dumps(summary, indent=2))
        m0 = next(iter(per_seed))
        me = marl_eval_json("magic_mj", env.name, algo.replace(",", "_"), per_seed[m0])
        ckpt_lib.atomic_write_text(path.with_name(path.stem + "_marl_eval.json"), json.dumps(me))
    return summary


def format_table(summary: dict[str, Any]) -> str:
    lines = [f"{summary['task']}  ({summary['algo']})"]
    for mode, r in summary["results"].items():
        parts = []
        for name in HEADLINE:
            if name in r:
                s = r[name]
                parts.append(f"{name} {s['mean']:.3f} (IQM {s['iqm']:.3f}, 95% CI {s['iqm_ci_low']:.3f}-{s['iqm_ci_high']:.3f})")
        lines.append(f"  {mode:13} " + "; ".join(parts))
        if "feasibility" in r:
            f = r["feasibility"]
            lines.append(
                f"  {'':13} feasible steps {100 * f['clean_step_rate']:.2f}% (boundary {100 * f['boundary_step_rate']:.2f}%, "
                f"collision {100 * f['collision_step_rate']:.2f}%, wheel limit {100 * f['wheel_limit_step_rate']:.2f}%)"
            )
        if "graph_density" in r:
            lines.append(f"  {'':13} graph density per round {', '.join(f'{d:.3f}' for d in r['graph_density'])}")
    return "\n".join(lines)
