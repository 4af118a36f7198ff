"""The shipped barrier policy in the Robotarium simulator V2 with V2's own barrier certificate
(`create_uni_barrier_certificate_with_boundary`, its defaults) instead of the one it was trained
with, on seeds 0-39 (docs/results/robotarium.md, issue 35 item 4):

    magic-mj export-robotarium --run magic_mj/pretrained/soccer-3v2-magic-cbf --out /tmp/exprps
    python eval/robotarium_v2_rps_barrier.py [--export /tmp/exprps] [--episodes 40] [--out rows.jsonl]

One JSON row per episode (seed, started, success, outcome, V2's error counts), appended as each
episode ends; compare with the same seeds' rows of v2-soccer-3v2-magic-cbf-motor-400.json.
"""

import argparse
import json

from magic_mj.robotarium import check

KEYS = ("seed", "started", "success", "outcome", "errors", "init_iterations", "steps_taken")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--export", default="/tmp/exprps")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="/tmp/rps-40.jsonl")
    args = ap.parse_args(argv)
    with open(args.out, "a") as out:

        def row(r):
            out.write(json.dumps({k: v for k, v in r.items() if k in KEYS}, default=float) + "\n")
            out.flush()

        check.run_simulator(
            args.export, args.episodes, seed=args.seed, barrier="rps", deterministic=True, progress=row
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
