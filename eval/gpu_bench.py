"""The physics and task-step throughput table of docs/physics.md, in one run on one GPU.

    python eval/gpu_bench.py --out results.jsonl --budget 420

Runs, in priority order, MJX physics-only and full task steps for the 5-robot soccer scene and the
10-robot pursuit scene at several batch sizes and both fidelities, appending one JSON object per
configuration to --out as soon as it is measured (a timeout keeps what was done), and stops
starting new configurations after --budget seconds. Prints a table at the end, and exits with
status 1 when any configuration failed (its row holds the error), so a failed row fails the stage.
Needs magic_mj importable (`pip install -e .`, or PYTHONPATH=. from the repository root).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from magic_mj import bench

PLAN = [
    # (scene, fidelity, batch, physics_only)
    ("soccer-3v2", "planar", 8192, True),
    ("soccer-3v2", "planar", 8192, False),
    ("soccer-3v2", "planar", 32768, True),
    ("soccer-3v2", "planar", 1024, True),
    ("pursuit-10", "planar", 8192, True),
    ("pursuit-10", "planar", 8192, False),
    ("pursuit-5", "planar", 8192, False),
    ("soccer-3v2", "wheeled", 8192, True),
    ("pursuit-10", "wheeled", 8192, True),
    ("pursuit-10", "planar", 32768, True),
    ("pursuit-10", "planar", 1024, True),
    ("soccer-3v2", "wheeled", 1024, True),
    ("soccer-3v2", "wheeled", 32768, True),
    ("pursuit-10", "wheeled", 1024, True),
    ("pursuit-10", "wheeled", 32768, True),
    ("soccer-3v2", "planar", 32768, False),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="bench.jsonl")
    ap.add_argument("--budget", type=float, default=420.0, help="seconds after which no new config starts")
    ap.add_argument("--steps", type=int, default=40, help="steps per timed call")
    ap.add_argument("--cpu-steps", type=int, default=1000)
    ap.add_argument("--only", default="", help="comma-separated indices into the plan")
    ap.add_argument(
        "--batch", type=int, default=None, help="run every row at this batch instead (smoke tests)"
    )
    args = ap.parse_args(argv)
    plan = PLAN if not args.only else [PLAN[int(i)] for i in args.only.split(",")]
    if args.batch is not None:
        plan = [(scene, fid, args.batch, phys) for scene, fid, _, phys in plan]
    t0 = time.time()
    rows = []
    for scene, fid, batch, phys in plan:
        if time.time() - t0 > args.budget:
            print(
                f"budget reached; skipping {scene} {fid} {batch} {'physics' if phys else 'task'}", flush=True
            )
            continue
        t = time.time()
        try:
            r = bench.as_dict(
                bench.run(scene, fid, batch, args.steps, physics_only=phys, cpu_steps=args.cpu_steps)
            )
        except Exception as e:  # keep going: one failed config must not lose the others
            r = {
                "scene": scene,
                "fidelity": fid,
                "batch": batch,
                "mode": "physics" if phys else "task",
                "error": repr(e),
            }
        r["wall_s"] = round(time.time() - t, 1)
        rows.append(r)
        with open(args.out, "a") as f:
            f.write(json.dumps(r) + "\n")
        print(json.dumps(r), flush=True)
    print(
        f"\n{'scene':12} {'fid':8} {'batch':>6} {'mode':8} {'compile s':>9} {'ctrl steps/s':>14} {'env steps/s':>12} {'C MuJoCo/s':>10}"
    )
    for r in rows:
        if "error" in r:
            print(f"{r['scene']:12} {r['fidelity']:8} {r['batch']:>6} {r['mode']:8} ERROR {r['error'][:60]}")
            continue
        env_rate = "" if r["env_steps_per_s"] is None else f"{r['env_steps_per_s']:.0f}"
        print(
            f"{r['scene']:12} {r['fidelity']:8} {r['batch']:>6} {r['mode']:8} {r['compile_s']:>9.1f} "
            f"{r['control_steps_per_s']:>14.0f} {env_rate:>12} {r['cpu_mujoco_control_steps_per_s']:>10.0f}"
        )
    print("device:", rows[0].get("device") if rows else "?", "| XLA_FLAGS:", os.environ.get("XLA_FLAGS", ""))
    failed = [r for r in rows if "error" in r]
    if failed:
        print(f"{len(failed)} of {len(rows)} configurations failed", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
