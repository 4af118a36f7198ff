"""Checkpoint selection: evaluate every kept checkpoint of a run on validation episodes and export
the best one as a policy.

    magic-mj select-checkpoint --run runs/soccer --episodes 100       # -> runs/soccer/best/
    magic-mj eval --run runs/soccer/best --episodes 1000              # the test figure

PPO runs oscillate (soccer-3v2's success moves between 5% and 30% from one 50K-step stretch to the
next), so a run's last checkpoint is a draw from its oscillation; the usual remedy is to keep the
checkpoint that does best on held-out evaluation episodes. Validation episodes start from seed
`VALIDATION_SEED` (2000), which `magic-mj eval` (seeds 1000, 1001, ...) never uses, so the figure
`eval` reports for the selected policy is not the one it was selected on. Every checkpoint is
evaluated by one compiled program (the parameters are its argument).

Writes OUT/ (default RUN/best): the exported policy (recipe.json, params.msgpack, summary.json,
loadable wherever a run is: eval, render, export-robotarium, --init-from), selection.json (every
checkpoint's validation figures and the choice), selection.csv and selection.png.
"""

from __future__ import annotations

import csv
import io
import math
import pathlib
from typing import Any

import numpy as np

from magic_mj import acting, evaluate, fileio, runs

VALIDATION_SEED = 2000
"""Seed of the validation episodes (`magic-mj eval` uses 1000 + k)."""

HIGHER_IS_BETTER = {"success": True, "return": True, "steps_taken": False}
"""The metrics a checkpoint can be selected by, and their direction."""


def select_checkpoint(
    run: str | pathlib.Path,
    episodes: int = 100,
    metric: str = "success",
    mode: str = "deterministic",
    min_feasible: float | None = None,
    stride: int = 1,
    batch: int = 256,
    seed: int = VALIDATION_SEED,
    out: str | pathlib.Path | None = None,
    task_overrides: dict[str, Any] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate every `stride`-th kept checkpoint of `run` (the newest always) on `episodes`
    validation episodes and export the best by `metric` to `out` (default RUN/best).

    min_feasible (robot tasks): only checkpoints whose validation episodes have at least this
    fraction of control steps passing all three Robotarium checks are eligible. Ties go to the
    later checkpoint. Returns what selection.json holds.
    """
    import jax

    from magic_mj.learn import checkpoint as ckpt_lib

    if metric not in HIGHER_IS_BETTER:
        raise ValueError(f"unknown metric {metric!r}; choose one of {', '.join(HIGHER_IS_BETTER)}")
    if mode not in ("deterministic", "stochastic"):
        raise ValueError(f"unknown mode {mode!r}; choose deterministic or stochastic")
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be an integer >= 1, got {stride!r}")
    if min_feasible is not None and not 0.0 <= min_feasible <= 1.0:
        raise ValueError(f"min_feasible is a fraction of control steps in [0, 1], got {min_feasible!r}")
    run = pathlib.Path(run)
    exp = runs.assemble(runs.with_task(runs.read_run_recipe(run), None, **(task_overrides or {})))
    ckpt_dir = run / "checkpoints"
    nothing = ValueError(
        f"{str(run)!r} has no checkpoints to select from (an exported policy has one set of parameters)"
    )
    if not ckpt_dir.is_dir():
        raise nothing
    env, policy = exp.env, exp.policy
    like = jax.eval_shape(lambda k: policy.init(k, env.n_agents), jax.random.key(0))
    evaluate_params = acting.episode_runner(
        env,
        lambda params: runs.run_actor(exp, params, deterministic=mode == "deterministic"),
        episodes,
        batch=batch,
    )
    rows = []
    with ckpt_lib.Checkpointer(ckpt_dir, read_only=True) as ckpt:
        steps = ckpt.steps()
        if not steps:
            raise nothing
        steps = sorted(set(steps[::-1][::stride]))  # every stride-th counted back from the newest
        out = fileio.ensure_writable_dir(run / "best" if out is None else out)
        iterator = steps
        if progress:
            from tqdm.auto import tqdm

            iterator = tqdm(steps, desc="checkpoints", unit="ckpt")
        for step in iterator:
            metrics = evaluate_params(ckpt.restore_params(step, like), seed).metrics
            rows.append(_row(step, ckpt.read_meta(step), metrics))
            if len(rows) == 1:  # what the task reports is known after its first checkpoint
                _check_reported(rows[0], metric, min_feasible, env.name)
    eligible = [r for r in rows if min_feasible is None or r.get("feasible", math.nan) >= min_feasible]
    if not eligible:
        best_feasible = max((r.get("feasible", math.nan) for r in rows), default=math.nan)
        raise ValueError(f"no checkpoint of {str(run)!r} has >= {min_feasible:.1%} feasible control steps "
                         f"(best {best_feasible:.1%}); lower --min-feasible")  # fmt: skip
    sign = 1.0 if HIGHER_IS_BETTER[metric] else -1.0
    best = max(eligible, key=lambda r: (sign * r[metric], r["update"]))
    runs.export_policy(run, out, step=int(best["update"]))
    result = {"run": str(run), "out": str(out), "metric": metric, "mode": mode, "episodes": episodes, "validation_seed": seed,
              "min_feasible": min_feasible, "task_overrides": task_overrides or {}, "selected": best,
              "checkpoints": rows}  # fmt: skip
    fileio.atomic_write_text(out / "selection.json", fileio.dumps(result, sort_keys=False))
    fileio.atomic_write_text(out / "selection.csv", _csv(rows))
    _plot(rows, best, metric, run, out / "selection.png")
    return result


def _check_reported(row: dict[str, float], metric: str, min_feasible: float | None, task: str) -> None:
    if min_feasible is not None and "feasible" not in row:
        raise ValueError(f"--min-feasible: {task} has no Robotarium feasibility checks (a robot task has)")
    if metric not in row:
        raise ValueError(
            f"{task} does not report {metric!r}; choose one of {', '.join(m for m in HIGHER_IS_BETTER if m in row)}"
        )


def _row(step: int, meta: dict[str, Any], metrics: dict[str, np.ndarray]) -> dict[str, float]:
    """One checkpoint's validation figures: every headline metric's mean and SE over episodes, and
    the feasible-step rate where the task has the Robotarium checks."""
    row: dict[str, float] = {"update": float(step), "env_steps": float(meta.get("env_steps", math.nan))}
    for name in evaluate.HEADLINE:
        if name in metrics:
            v = np.asarray(metrics[name], np.float64)
            row[name] = float(v.mean())
            row[f"{name}_se"] = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0
    if "control_steps" in metrics:
        row["feasible"] = evaluate.feasibility_rates(metrics)["clean_step_rate"]
    return row


def _csv(rows: list[dict[str, float]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _plot(rows, best, metric, run: pathlib.Path, path: pathlib.Path) -> None:
    """Validation metric (+- SE) of every checkpoint against env steps, the training curve
    (smoothed over 10 logged rows) behind it, the selected checkpoint marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from magic_mj import results

    fig, ax = plt.subplots(figsize=(7, 4))
    csv_path = run / "metrics.csv"
    if csv_path.is_file():
        _, logged = fileio.read_metrics_csv(csv_path, drop_torn_tail=True)
        if logged and metric in logged[0]:
            ax.plot([r["env_steps"] for r in logged], results.smooth([r[metric] for r in logged]), color="0.7",
                    label=f"training {metric} (smoothed)")  # fmt: skip
    x = [r["env_steps"] for r in rows]
    ax.errorbar(x, [r[metric] for r in rows], yerr=[r[f"{metric}_se"] for r in rows], fmt="o-", ms=3,
                label=f"validation {metric} (+- SE)")  # fmt: skip
    ax.plot([best["env_steps"]], [best[metric]], "r*", ms=14, label=f"selected: update {int(best['update'])}")
    ax.set_xlabel("env steps")
    ax.set_ylabel(metric)
    ax.set_title(f"checkpoint selection: {run.name}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fileio.save_figure(fig, path)
    plt.close(fig)
