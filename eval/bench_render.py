"""Rendering throughput: frames/s of `magic_mj.render.EpisodeRenderer` per camera and quality.

Replays a synthetic episode (soccer: 3 blue learners, 2 red; pursuit-5: 5 blue, the prey, vision
rings; robots on smooth random paths, soft all-to-all communication graphs, per-step text) and
times `render_frame` after a warm-up, in CPU seconds of this process (what a loaded machine does
not distort) and wall seconds. "full" draws edges and the text strip (what a video uses); "bare"
draws neither, to show the overlays' cost. `--quality fast full` compares the renderer's default
(no multisampling, coarser tessellation) with the model's own visual settings. On a machine
without a display the script selects MUJOCO_GL=egl (GPU EGL with an NVIDIA driver, Mesa's CPU
llvmpipe otherwise); the GL renderer string in the output says which one ran.

    python eval/bench_render.py [--scene pursuit-5] [--quality fast full] [--frames 60] [--trails] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

from magic_mj import render


def synthetic_recording(scene, n_frames: int, seed: int = 0) -> render.Recording:
    """An episode of `scene`: robots on smooth random paths inside the arena, soft graphs among
    the blue robots; pursuit scenes also get the prey and vision rings (pursuit-5's radius)."""
    import numpy as np

    from magic_mj import robot

    rng = np.random.default_rng(seed)
    n = scene.n_robots
    x0, x1, y0, y1 = robot.ARENA_BOUNDS
    t = np.arange(n_frames)[:, None] * robot.CONTROL_DT
    phase, freq = rng.uniform(0, 2 * np.pi, (2, n)), rng.uniform(0.1, 0.3, (2, n))
    x = 0.8 * x1 * np.sin(2 * np.pi * freq[0] * t + phase[0])
    y = 0.8 * y1 * np.sin(2 * np.pi * freq[1] * t + phase[1])
    yaw = np.arctan2(np.gradient(y, axis=0), np.gradient(x, axis=0))
    qpos = np.repeat(np.asarray(scene.model.qpos0)[None], n_frames, 0)
    adr = scene.robot_qpos_adr
    if scene.fidelity == "planar":
        qpos[:, adr], qpos[:, adr + 1], qpos[:, adr + 2] = x, y, yaw
    else:
        qpos[:, adr], qpos[:, adr + 1], qpos[:, adr + 2] = x, y, robot.WHEEL_RADIUS
        qpos[:, adr + 3], qpos[:, adr + 6] = np.cos(yaw / 2), np.sin(yaw / 2)
        qpos[:, adr + 4], qpos[:, adr + 5] = 0.0, 0.0
    if scene.ball_qpos_adr >= 0:
        qpos[:, scene.ball_qpos_adr] = 0.5 * np.sin(t[:, 0])
        qpos[:, scene.ball_qpos_adr + 1] = 0.3 * np.cos(t[:, 0])
    n_agents = scene.config.n_blue
    graphs = rng.uniform(0.2, 1.0, (n_frames, 2, n_agents, n_agents)).astype(np.float32)
    del x0, y0
    pursuit = scene.config.arena == "pursuit"
    return render.Recording(
        qpos=qpos,
        task=scene.config.arena,
        graphs=graphs,
        agent_robot=np.arange(n_agents),
        text={"score": np.zeros((n_frames, 2), int), "steps": np.arange(n_frames)},
        vision_radius=0.428 if pursuit else None,
        prey_xy=np.array([0.3, 0.2]) if pursuit else None,
    )


def gl_renderer_string() -> str:
    """GL_RENDERER of the current context (e.g. 'llvmpipe' or an NVIDIA GPU), or '?'."""
    try:
        from OpenGL import GL

        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception:  # noqa: BLE001 - informational only
        return "?"


def bench(scene, camera: str, width: int, height: int, n_frames: int, full: bool, trails: bool,
          quality: str = "fast") -> dict:  # fmt: skip
    rec = synthetic_recording(scene, n_frames + 3)
    with render.EpisodeRenderer(
        scene, width, height, camera=camera, edges=full, text=full, trails=trails, quality=quality
    ) as r:
        gl = gl_renderer_string()
        for t in range(3):  # warm-up: shader compilation, texture upload
            r.render_frame(rec, t)
        start, cpu0 = time.perf_counter(), time.process_time()
        for t in range(3, n_frames + 3):
            r.render_frame(rec, t)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu0
    return {
        "camera": camera,
        "quality": quality,
        "mode": "full" if full else "bare",
        "trails": trails,
        "width": width,
        "height": height,
        "frames": n_frames,
        "seconds": round(elapsed, 4),
        "fps": round(n_frames / elapsed, 2),
        "ms_per_frame": round(1000 * elapsed / n_frames, 2),
        "cpu_ms_per_frame": round(1000 * cpu / n_frames, 2),
        "cpu_fps": round(n_frames / cpu, 2) if cpu > 0 else None,
        "gl_renderer": gl,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60, help="timed frames per configuration")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--cameras", nargs="+", default=["top", "perspective"])
    parser.add_argument("--scene", default="soccer-3v2", choices=["soccer-3v2", "pursuit-5"])
    parser.add_argument("--quality", nargs="+", default=["fast"], choices=list(render.QUALITIES))
    parser.add_argument("--trails", action="store_true", help="also draw trails in the full mode")
    parser.add_argument("--no-bare", action="store_true", help="skip the bare (no overlays) runs")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args(argv)

    backend = render.ensure_headless_gl()  # before the first mujoco import (scene below)
    from magic_mj import scene as scene_lib

    if args.scene == "pursuit-5":
        scene = scene_lib.build(scene_lib.SceneConfig(arena="pursuit", n_blue=5, n_red=1, ball=False))
    else:
        scene = scene_lib.build(scene_lib.SceneConfig(arena="soccer", n_blue=3, n_red=2))
    rows = []
    for quality in args.quality:
        for camera in args.cameras:
            for full in (True,) if args.no_bare else (True, False):
                rows.append(bench(scene, camera, args.width, args.height, args.frames, full,
                                  args.trails and full, quality))  # fmt: skip
    result = {
        "benchmark": "render",
        "mujoco_gl": backend,
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "results": rows,
    }
    if args.json:
        print(json.dumps(result))  # one line: eval/gpu_call_all.sh keeps the last line
    else:
        print(f"MUJOCO_GL={backend}  GL renderer: {rows[0]['gl_renderer'] if rows else '?'}")
        print(f"{'quality':<8} {'camera':<12} {'mode':<5} {'size':>9} {'frames/s':>9} {'cpu ms/frame':>13}")
        for r in rows:
            size = f"{r['width']}x{r['height']}"
            print(f"{r['quality']:<8} {r['camera']:<12} {r['mode']:<5} {size:>9} {r['fps']:>9.1f} "
                  f"{r['cpu_ms_per_frame']:>13.1f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
