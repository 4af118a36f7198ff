"""Evaluation: aggregate episode metrics with the marl-eval protocol, write marl-eval JSON.

- `run_episodes(env, actor, n_episodes)` (from `magic_mj.acting`) runs batched episodes to their
  end and returns every episode's metrics (the env's `metrics` at its final step) plus
  communication statistics.
- `iqm` / `bootstrap_ci`: interquartile mean and stratified-bootstrap 95% confidence intervals over
  episodes within seeds (seeds are the strata), as rliable / marl-eval compute them
  (shared/research/marl.md 3.3).
- `marl_eval_json`: the marl-eval layout {env: {task: {algo: {run_k: {step_0: {...},
  absolute_metrics: {...}}}}}}.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from magic_mj.acting import EpisodeResults, graph_density, run_episodes  # noqa: F401  (public here too)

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
    return {
        "mean": float(allv.mean()),
        "se": se,
        "iqm": point,
        "iqm_ci_low": lo,
        "iqm_ci_high": hi,
        "n": int(allv.size),
    }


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


def marl_eval_json(
    env_name: str, task: str, algo: str, runs: dict[int, dict[str, np.ndarray]], step_count: int = 0
) -> dict[str, Any]:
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
    out["other_metrics"] = {
        k: float(v.mean()) for k, v in allm.items() if k not in HEADLINE and not k.startswith("feas/")
    }
    out["_per_seed"] = {
        s: {k: r.metrics[k] for k in HEADLINE if k in r.metrics} for s, r in enumerate(per_seed)
    }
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
    import pathlib

    from magic_mj import fileio, runs

    for name, value in (("episodes", episodes), ("seeds", seeds), ("batch", batch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"--{name} must be an integer >= 1, got {value!r}")
    if mode not in ("both", "deterministic", "stochastic"):
        raise ValueError(f"unknown mode {mode!r}; choose both, deterministic or stochastic")
    if out is not None:
        fileio.ensure_writable_dir(pathlib.Path(out).parent if pathlib.Path(out).suffix else out)
    env, algo, make_actor = runs.policy_source(policy, run, task, **(task_overrides or {}))
    if policy == "run":
        modes = ("deterministic", "stochastic") if mode == "both" else (mode,)
    else:
        modes = (policy,)  # a baseline has one behaviour, reported under its name
    result: dict[str, Any] = {
        m: _evaluate_actor(env, make_actor(m == "deterministic"), episodes, seeds, batch) for m in modes
    }
    per_seed = {m: r.pop("_per_seed") for m, r in result.items()}
    summary = {"task": env.name, "algo": algo, "run": run, "results": result}
    if out is not None:
        path = pathlib.Path(out)
        if not path.suffix:
            path = path / "eval.json"
        fileio.atomic_write_text(path, fileio.dumps(summary, sort_keys=False))
        m0 = next(iter(per_seed))
        me = marl_eval_json("magic_mj", env.name, algo.replace(",", "_"), per_seed[m0])
        fileio.atomic_write_text(
            path.with_name(path.stem + "_marl_eval.json"), fileio.dumps(me, indent=None, sort_keys=False)
        )
    return summary


def format_table(summary: dict[str, Any]) -> str:
    lines = [f"{summary['task']}  ({summary['algo']})"]
    for mode, r in summary["results"].items():
        parts = []
        for name in HEADLINE:
            if name in r:
                s = r[name]
                parts.append(
                    f"{name} {s['mean']:.3f} (IQM {s['iqm']:.3f}, 95% CI {s['iqm_ci_low']:.3f}-{s['iqm_ci_high']:.3f})"
                )
        lines.append(f"  {mode:13} " + "; ".join(parts))
        if "feasibility" in r:
            f = r["feasibility"]
            lines.append(
                f"  {'':13} feasible steps {100 * f['clean_step_rate']:.2f}% (boundary {100 * f['boundary_step_rate']:.2f}%, "
                f"collision {100 * f['collision_step_rate']:.2f}%, wheel limit {100 * f['wheel_limit_step_rate']:.2f}%)"
            )
        if "graph_density" in r:
            lines.append(
                f"  {'':13} graph density per round {', '.join(f'{d:.3f}' for d in r['graph_density'])}"
            )
    return "\n".join(lines)
