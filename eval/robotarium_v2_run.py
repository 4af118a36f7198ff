"""`robotarium-check` in parts: the simulator V2's episodes appended to a JSONL log (resumable, so a
long run can be split across processes or restarted), then magic_mj's MJX episodes from the logged
starts and the paired summary (issue 35 item 6).

    python -m eval.robotarium_v2_run sim --export DIR --seeds 0 400 --log v2.jsonl   # ~10 s an episode
    python -m eval.robotarium_v2_run mjx --export DIR --log v2.jsonl --out summary.json

`sim` runs `check.run_simulator` one seed at a time (initialization on, as the testbed's verifier)
and skips the seeds the log already holds. `mjx` runs `check.run_magic_mj_from` on the started
episodes' starts (the poses the initialization reached, the ball placed there), each episode with
the JAX key of its own seed (`check.episode_keys`: the same MJX episode whatever the batching),
and writes the summary `check.robotarium_check` writes, with per-episode rows and outcomes.
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib

import numpy as np


def logged(path) -> dict[int, dict]:
    """seed -> the episode's record, of a JSONL log (later lines win)."""
    out = {}
    p = pathlib.Path(path)
    if p.is_file():
        for line in p.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                out[int(r["seed"])] = r
    return out


def run_sim(export, seeds, log) -> None:
    from magic_mj.robotarium import check

    done = logged(log)
    with open(log, "a") as f:
        for seed in range(*seeds):
            if seed in done:
                continue
            (res,) = check.run_simulator(export, 1, seed=seed)
            res.pop("replay", None)
            f.write(json.dumps(res) + "\n")
            f.flush()
            print(seed, res.get("outcome"), res.get("decisions"), flush=True)


def run_mjx(export, log, out, seeds=None) -> dict:
    from magic_mj.robotarium import check

    every = logged(log)
    keep = sorted(every) if seeds is None else [s for s in sorted(every) if seeds[0] <= s < seeds[1]]
    rows = [every[s] for s in keep]
    sim = [r for r in rows if r["started"]]
    starts = np.array([r["start"] for r in sim])
    balls = np.array([r["ball_start"] for r in sim]) if sim[0].get("ball_start") is not None else None
    from magic_mj.robotarium import export as export_lib

    config = export_lib.load_config(export)
    mj = check.run_magic_mj_from(export, starts, balls, barrier=config["run"]["barrier"]["enabled"],
                                 deterministic=config["run"]["deterministic"], episode_seeds=[r["seed"] for r in sim])  # fmt: skip
    summary = {
        "export": str(export), "task": config["task"]["name"], "method": config["policy"]["method"],
        "barrier": bool(config["run"]["barrier"]["enabled"]), "deterministic": bool(config["run"]["deterministic"]),
        "motor_model": bool(config["run"].get("motor_model", False)),
        "start_spacing": config["task"].get("soccer", {}).get("start_spacing"), "mjx_keys": "check.episode_key(0, seed)",
        "episodes": len(rows), "started": len(sim), "seeds": [keep[0], keep[-1]],
        "not_started_seeds": [r["seed"] for r in rows if not r["started"]],
        "hard_errors": {k: int(sum(r["errors"][k] for r in sim)) for k, _, _ in check.KEYS},
        "init_iterations": {"mean": float(np.mean([r["init_iterations"] for r in sim])),
                            "max": int(max(r["init_iterations"] for r in sim))},
        "rows": check.compare(sim, mj), "paired": check.paired(sim, mj),
        "outcomes": {"robotarium": dict(collections.Counter(r["outcome"] for r in sim)),
                     "magic_mj": {k: float(np.sum(mj[k])) for k in ("possession_lost", "stuck", "timeout", "own_goal") if k in mj}},
        "per_episode": [{"seed": r["seed"], "robotarium": float(r["success"]), "robotarium_outcome": r["outcome"],
                         "magic_mj": float(m), "init_iterations": r["init_iterations"],
                         **{k: r["errors"][k] for k, _, _ in check.KEYS}}
                        for r, m in zip(sim, mj["success"], strict=True)],
    }  # fmt: skip
    if out:
        pathlib.Path(out).write_text(json.dumps(summary, indent=1))
    p = summary["paired"]
    print(
        f"episodes {summary['episodes']}, started {summary['started']}, hard errors {summary['hard_errors']}"
    )
    print(f"success V2 {summary['rows']['success']['robotarium']['mean']:.4f} +- {summary['rows']['success']['robotarium']['se']:.4f}, "
          f"MJX same starts {summary['rows']['success']['magic_mj']['mean']:.4f} +- {summary['rows']['success']['magic_mj']['se']:.4f}; "
          f"paired {p['difference']:+.4f} +- {p['difference_se']:.4f} (both {p['both']}, neither {p['neither']}, "
          f"V2 only {p['robotarium_only']}, MJX only {p['magic_mj_only']})")  # fmt: skip
    print("outcomes", summary["outcomes"])
    return summary


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("sim", "mjx"))
    ap.add_argument("--export", required=True)
    ap.add_argument("--seeds", type=int, nargs=2, default=None)
    ap.add_argument("--log", required=True)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.mode == "sim":
        run_sim(a.export, a.seeds or (0, 400), a.log)
    else:
        run_mjx(a.export, a.log, a.out, a.seeds)


if __name__ == "__main__":
    main()
