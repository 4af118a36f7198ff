"""After the GPU training runs: evaluate them, export the soccer policy for the demo, render the
sample videos and the baselines' success rates. One command on the device machine:

    python eval/gpu_post_train.py --runs /tmp/runs --out $OUT
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default="/tmp/runs")
    ap.add_argument("--out", default=os.environ.get("OUT", "/tmp/out"))
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--videos", action="store_true")
    ap.add_argument("--baselines", default="soccer-3v2,pursuit-5,pursuit-10")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from magic_mj import evaluate, runs

    root = pathlib.Path(args.runs)
    results = {}
    for run in sorted(p for p in root.iterdir() if (p / "recipe.json").is_file()):
        if not (run / "checkpoints").is_dir():
            continue
        t = time.time()
        try:
            results[run.name] = evaluate.evaluate_run(run=str(run), episodes=args.episodes, batch=1000, mode="both",
                                                      out=str(run / "eval.json"))
        except Exception as e:  # keep the others
            results[run.name] = {"error": repr(e)}
        print(run.name, f"{time.time() - t:.0f}s", json.dumps(results[run.name])[:600], flush=True)
    for task in [t for t in args.baselines.split(",") if t]:
        for pol in ("random", "scripted"):
            t = time.time()
            results[f"baseline/{task}/{pol}"] = evaluate.evaluate_run(policy=pol, task=task, episodes=args.episodes, batch=1000)
            print(task, pol, f"{time.time() - t:.0f}s", json.dumps(results[f"baseline/{task}/{pol}"])[:400], flush=True)
    (pathlib.Path(args.out) / "eval_all.json").write_text(json.dumps(results, indent=2))
    for run in sorted(p for p in root.iterdir() if (p / "checkpoints").is_dir()):
        runs.export_policy(run, root / f"export-{run.name}")
    if args.videos:
        from magic_mj import video

        for name in ("soccer-magic", "pursuit-magic"):
            if (root / name / "checkpoints").is_dir():
                p = video.render_to_file(str(root / f"{name}.mp4"), run=str(root / name), episodes=4, width=480,
                                         height=360, progress=False)
                print("video", p, flush=True)


if __name__ == "__main__":
    main()
