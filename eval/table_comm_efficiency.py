"""Thesis Table 3.4 (communication efficiency), from runs on disk.

    python eval/table_comm_efficiency.py --runs runs/easy --out docs/results/table_3_4

Every run under --runs (a directory holding recipe.json, e.g. trained from train/grid-pp-easy-*.toml)
is evaluated twice over --episodes episodes with its stochastic policy, as the thesis's training
statistics are: once as trained, once with every communication link cut (an all-zero link mask,
which makes each method exactly its communication-blocked variant). Per run:

    density      mean density of the first communication graph over the episodes' steps
                 (1 = every alive agent hears every other)
    steps        mean steps taken with communication
    improvement  steps without communication - steps with it
    efficiency   improvement / density

then mean +- standard error over the seeds of a method. Writes <out>.md, <out>.json and a bar chart
<out>.png, with the thesis's numbers beside ours.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
from collections import defaultdict

from magic_mj import fileio, results
from magic_mj.results import find_runs, mean_se, run_log

THESIS = {  # Table 3.4: density, avg steps w/ comms, improvement, improvement / density
    "magic": (0.644, 8.504, 7.562, 11.743),
    "commnet": (0.667, 9.216, 6.455, 9.681),
    "ic3net": (0.638, 9.208, 6.421, 10.058),
    "tarmac": (0.856, 9.376, 5.958, 6.956),
    "gacomm": (0.514, 9.334, 5.868, 11.391),
}
COLUMNS = ("density", "steps", "steps_blocked", "improvement", "efficiency")


def evaluate(run_dir: pathlib.Path, episodes: int, seed: int) -> dict:
    import jax.numpy as jnp

    from magic_mj import acting, runs

    loaded = runs.load_run(run_dir)
    env, n = loaded.env, loaded.env.n_agents

    def steps_and_density(link_mask_fn):
        actor = acting.policy_actor(
            loaded.policy,
            loaded.params,
            env,
            link_mask_fn=link_mask_fn,
            bound=acting.recipe_bound(loaded.recipe),
        )
        res = acting.run_episodes(env, actor, episodes, batch=min(episodes, 1000), seed=seed)
        return float(res.metrics["steps_taken"].mean()), float(res.density[:, 0].mean())

    steps, density = steps_and_density(None)
    blocked, _ = steps_and_density(lambda key, state: jnp.zeros((n, n), jnp.float32))
    improvement = blocked - steps
    return {
        "run": str(run_dir), "method": loaded.recipe.method, "env_steps": trained_steps(run_dir),
        "density": density, "steps": steps,
        "steps_blocked": blocked, "improvement": improvement,
        "efficiency": improvement / density if density > 0 else float("nan"),
    }  # fmt: skip


def trained_steps(run_dir: pathlib.Path) -> int | None:
    """Env steps the run was trained for (its last metrics.csv row), None if it has no log."""
    if not (run_dir / "metrics.csv").is_file():
        return None
    rows = run_log(run_dir)[2]
    return int(rows[-1]["env_steps"]) if rows else None


def summarize(rows: list[dict]) -> dict[str, dict]:
    by = defaultdict(list)
    for r in rows:
        by[r["method"]].append(r)
    order = [m for m in THESIS if m in by] + sorted(set(by) - set(THESIS))
    return {
        m: {"seeds": len(by[m]), "env_steps": sorted({r["env_steps"] for r in by[m]}, key=str),
            **{c: mean_se([r[c] for r in by[m]]) for c in COLUMNS}}
        for m in order
    }  # fmt: skip


def markdown(summary: dict[str, dict]) -> str:
    head = "| method | seeds | env steps | graph density | steps w/ comm | steps w/o comm | improvement | improvement / density | thesis (density / steps / impr. / impr./dens.) |"
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for m, s in summary.items():
        cells = " | ".join(f"{s[c][0]:.3f} +- {s[c][1]:.3f}" for c in COLUMNS)
        thesis = " / ".join(f"{x:.3f}" for x in THESIS[m]) if m in THESIS else ""
        steps = ", ".join(f"{x / 1e6:g}M" if x else "?" for x in s["env_steps"])
        lines.append(f"| {m} | {s['seeds']} | {steps} | {cells} | {thesis} |")
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, dict], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(summary)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, col, idx, title in [(axes[0], "steps", 1, "steps taken with communication"),
                                (axes[1], "efficiency", 3, "improvement / graph density")]:  # fmt: skip
        x = range(len(methods))
        ax.bar([i - 0.2 for i in x], [summary[m][col][0] for m in methods], 0.4,
               yerr=[0 if math.isnan(summary[m][col][1]) else summary[m][col][1] for m in methods], label="magic_mj")  # fmt: skip
        ax.bar(
            [i + 0.2 for i in x], [THESIS.get(m, (math.nan,) * 4)[idx] for m in methods], 0.4, label="thesis"
        )
        ax.set_xticks(list(x), methods)
        ax.set_title(title)
    axes[0].legend()
    fig.suptitle("Predator-prey 5x5, 3 predators (thesis Table 3.4)")
    fig.tight_layout()
    fileio.save_figure(fig, path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, help="run directories, or folders of them")
    ap.add_argument("--episodes", type=int, default=1000, help="episodes per evaluation, default 1000")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed, default 0")
    ap.add_argument("--out", default=None, help="write <out>.md, <out>.json and <out>.png")
    args = ap.parse_args()
    dirs = find_runs(args.runs, needs=("recipe.json",))
    if not dirs:
        raise SystemExit(f"table_comm_efficiency: no run directories (with recipe.json) under {args.runs}")
    rows = []
    for d in dirs:
        rows.append(evaluate(d, args.episodes, args.seed))
        print(json.dumps(rows[-1]), flush=True)
    summary = summarize(rows)
    text = markdown(summary)
    print(text, end="")
    if args.out:
        out = results.write_table(
            args.out, text.splitlines(), {"runs": rows, "summary": summary, "thesis": THESIS}
        )
        plot(summary, out.with_suffix(".png"))


if __name__ == "__main__":
    main()
