"""The Robotarium table of issue 18 from `magic-mj robotarium-check --out` JSON files: per policy
and barrier setting, success and the three error counts per episode in the Robotarium
simulator (V1, robotarium-python-simulator 0.0.0, when these were measured) beside magic_mj's MJX evaluation, and whether both checkers count the simulator's own
trajectories alike.

    python -m eval.robotarium_table --results docs/results/robotarium --out docs/results/robotarium/table

`--v2 FILE...` prints issue 35's table instead: per `robotarium-check --out` JSON of the simulator V2
(initialization on), started episodes, success in V2 and in MJX from the same starts, the paired
difference, MJX from its own draws, the errors by kind, the initialization's iterations.

    python -m eval.robotarium_table --v2 docs/results/robotarium/v2-soccer-3v2-magic-cbf-400.json \
        docs/results/robotarium/v2-soccer-3v2-magic-cbf-motor-400.json
"""

from __future__ import annotations

import argparse
import json
import pathlib

from magic_mj.results import write_table

ROWS = (
    "success",
    "steps_taken",
    "boundary_errors",
    "collision_errors",
    "actuator_errors",
    "feasible_step_share",
)


def cell(stats: dict) -> str:
    return f"{stats['mean']:.3f} +- {stats['se']:.3f}"


def table(results: list[dict]) -> list[str]:
    head = (
        ["policy", "barrier", "episodes"]
        + [f"{r} (sim / MJX)" for r in ROWS]
        + ["same trajectories: counts equal"]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [f"{r['task']} {r['method']}", "on" if r["barrier"] else "off", str(r["episodes"])]
        cells += [
            f"{cell(r['rows'][k]['robotarium'])} / {cell(r['rows'][k]['magic_mj'])}"
            for k in ROWS
            if k in r["rows"]
        ]
        same = r.get("same_trajectories")
        cells.append(f"{same['equal_episodes']} of {same['episodes']} episodes" if same else "")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def pct(stats: dict) -> str:
    return f"{100 * stats['mean']:.1f}% +- {100 * stats['se']:.1f}"


def v2_table(results: list[dict]) -> list[str]:
    head = ["policy", "barrier", "V2 commands", "episodes", "started", "success in V2", "MJX, same starts", "V2 - MJX (paired)",
            "MJX, own draws", "hard errors (boundary / collision)", "actuator warnings", "initialization iterations"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        rows, p, i = r["rows"], r["paired"], r["init_iterations"]
        own = r.get("magic_mj_own_draws", {}).get("success")
        hard = f"{rows['boundary_errors']['robotarium']['total']:.0f} / {rows['collision_errors']['robotarium']['total']:.0f}"
        commands = "MJX robot's speeds" if r.get("motor_model") else "clipped command"
        cells = [f"{r['task']} {r['method']}", "on" if r["barrier"] else "off", commands, str(r["episodes"]),
                 f"{r['started']} ({100 * r['started'] / r['episodes']:.0f}%)", pct(rows["success"]["robotarium"]),
                 pct(rows["success"]["magic_mj"]), f"{100 * p['difference']:+.1f} +- {100 * p['difference_se']:.1f} points",
                 pct(own) if own else "", hard, f"{rows['actuator_errors']['robotarium']['total']:.0f}",
                 f"{i['mean']:.0f} mean, {i['max']:.0f} max"]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", help="folder of robotarium-check JSON files")
    ap.add_argument("--out", help="output path without suffix (.md and .json written)")
    ap.add_argument(
        "--v2", nargs="+", help="robotarium-check JSON files of the simulator V2: print their table"
    )
    args = ap.parse_args(argv)
    if args.v2:
        print("\n".join(v2_table([json.loads(pathlib.Path(f).read_text()) for f in args.v2])))
        return 0
    if not args.results or not args.out:
        ap.error("give --results and --out (or --v2 FILE...)")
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
