"""The Robotarium table of issue 18 from `magic-mj robotarium-check --out` JSON files: per policy
and barrier setting, success and the three error counts per episode in the packaged Robotarium
simulator beside magic_mj's MJX evaluation, and whether both checkers count the simulator's own
trajectories alike.

    python -m eval.robotarium_table --results docs/results/robotarium --out docs/results/robotarium/table
"""

from __future__ import annotations

import argparse
import json
import pathlib

from magic_mj.results import write_table

ROWS = ("success", "steps_taken", "boundary_errors", "collision_errors", "actuator_errors", "feasible_step_share")


def cell(stats: dict) -> str:
    return f"{stats['mean']:.3f} +- {stats['se']:.3f}"


def table(results: list[dict]) -> list[str]:
    head = ["policy", "barrier", "episodes"] + [f"{r} (sim / MJX)" for r in ROWS] + ["same trajectories: counts equal"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [f"{r['task']} {r['method']}", "on" if r["barrier"] else "off", str(r["episodes"])]
        cells += [f"{cell(r['rows'][k]['robotarium'])} / {cell(r['rows'][k]['magic_mj'])}" for k in ROWS if k in r["rows"]]
        same = r.get("same_trajectories")
        cells.append(f"{same['equal_episodes']} of {same['episodes']} episodes" if same else "")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", required=True, help="folder of robotarium-check JSON files")
    ap.add_argument("--out", required=True, help="output path without suffix (.md and .json written)")
    args = ap.parse_args(argv)
    files = sorted(pathlib.Path(args.results).glob("*-barrier-*.json"))
    if not files:
        raise SystemExit(f"no robotarium-check results (*-barrier-*.json) in {args.results}")
    results = [json.loads(f.read_text()) for f in files]
    results.sort(key=lambda r: (r["task"], r["barrier"]))
    lines = table(results)
    write_table(args.out, lines, results)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
