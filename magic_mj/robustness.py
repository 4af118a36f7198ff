"""Robustness sweeps: success of trained policies against the level of one perturbation.

    magic-mj robustness --run runs/a --run runs/b --param mass --levels 0,0.1,0.2,0.4

For each run and level, the run's task is rebuilt with that perturbation (`magic_mj.randomize`;
dynamics levels are drawn per episode as U(1 - level, 1 + level) x nominal) and the policy is
evaluated; the result is a PNG with one line per run (mean success, 95% bootstrap interval) and
the same numbers as JSON beside it. `--fidelity wheeled` evaluates planar-trained policies on the
wheeled model (the transfer check).
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

from magic_mj import acting, evaluate, fileio, randomize, runs


def _mean_ci(values: np.ndarray) -> dict[str, float]:
    point, lo, hi = evaluate.bootstrap_ci([values], stat=np.mean, reps=1000)
    return {"mean": point, "ci_low": lo, "ci_high": hi}


def sweep(
    run_dirs: list[str],
    param: str,
    levels: list[float],
    episodes: int = 200,
    fidelity: str | None = None,
    out: str | None = "robustness.png",
    batch: int = 256,
    seed: int = 0,
    task_overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Success (mean, 95% interval), feasibility and steps taken of every run at every level
    (`task_overrides` apply at every level)."""
    field = randomize.resolve(param)
    # One perturbation per level, each validated before any work.
    perturbations = [randomize.with_level(randomize.DomainRandomization(), field, level) for level in levels]
    if out is not None:
        _check_png(out)
    result: dict[str, Any] = {"param": field, "levels": list(levels), "episodes": episodes, "runs": {}}
    for run in run_dirs:
        base = runs.load_run(run)  # its policy and parameters serve every level
        curve = []
        for level, dr in zip(levels, perturbations, strict=True):
            over = dict(task_overrides or {}) | ({} if fidelity is None else {"fidelity": fidelity})
            messages = {}
            if field in ("message_dropout", "message_noise"):  # policy-side: the env stays nominal
                messages[field] = getattr(dr, field)
            else:
                over[field] = getattr(dr, field)
            # The same assembly as training and eval; message dropout / noise act on the policy.
            exp = runs.assemble(runs.with_task(base.recipe, **over), **messages)
            actor = runs.run_actor(exp, base.params, deterministic=False)
            res = acting.run_episodes(exp.env, actor, episodes, batch=batch, seed=seed)
            entry = {"level": level, "success": _mean_ci(res.metrics["success"])}
            if "control_steps" in res.metrics:
                entry["feasibility"] = evaluate.feasibility_rates(res.metrics)
            entry["steps_taken"] = float(res.metrics["steps_taken"].mean())
            curve.append(entry)
        result["runs"][run] = curve
    if out is not None:
        path = pathlib.Path(out)
        _plot(result, path, fidelity)
        fileio.atomic_write_text(path.with_suffix(".json"), fileio.dumps(result, sort_keys=False))
        result["files"] = {"plot": str(path), "json": str(path.with_suffix(".json"))}
    return result


def _check_png(out: str) -> None:
    if pathlib.Path(out).suffix.lower() != ".png":
        raise ValueError(f"the robustness plot is a PNG; got {out!r}")
    fileio.check_writable_file(out, "the robustness plot")


def _plot(result: dict[str, Any], path: pathlib.Path, fidelity: str | None) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for run, curve in result["runs"].items():
        x = [c["level"] for c in curve]
        y = [c["success"]["mean"] for c in curve]
        lo = [c["success"]["ci_low"] for c in curve]
        hi = [c["success"]["ci_high"] for c in curve]
        label = pathlib.Path(run).name
        ax.plot(x, y, marker="o", label=label)
        ax.fill_between(x, lo, hi, alpha=0.2)
    unit = "control steps" if result["param"] == "latency" else "level"
    ax.set_xlabel(f"{result['param']} ({unit})")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    title = f"robustness to {result['param']}"
    if fidelity:
        title += f" (evaluated on {fidelity})"
    ax.set_title(title)
    ax.legend(fontsize="small")
    fileio.save_figure(fig, path, dpi=100)
