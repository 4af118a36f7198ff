"""Run a policy (trained run, scripted or random) and write its episodes as a video.

`record_episodes` rolls out K episodes and turns them into `render.Recording`s with one frame per
0.033 s control step and the communication graph of each decision held over its control steps;
`render_to_file` renders them (tiled when K > 1) with `render.render_episodes`.
"""

from __future__ import annotations

import numpy as np

from magic_mj import acting, render

DEFAULT_SIZE = (640, 480)
"""Pixels of a one-episode video."""
DEFAULT_TILE_SIZE = (480, 360)
"""Pixels of each tile when several episodes are tiled into one video."""


def _check_renderable(env) -> None:
    if env.scene is None:
        raise ValueError(
            f"{env.name} has no robot scene to render; rendering covers soccer and pursuit tasks"
        )


def _actor_for(policy: str, run: str | None, task: str | None, deterministic: bool, task_overrides=None):
    from magic_mj import runs

    env, _, make_actor = runs.policy_source(policy, run, task, **(task_overrides or {}))
    return env, make_actor(deterministic)


def record_episodes(env, actor, episodes: int, seed: int = 0) -> list[render.Recording]:
    """K episodes of `actor` on `env` as Recordings (robot tasks only)."""
    _check_renderable(env)
    res = acting.run_episodes(env, actor, episodes, batch=episodes, seed=seed, record=True)
    k = env.decision_every
    recs = []
    for e in range(episodes):
        n_dec = int(res.lengths[e])
        qpos = res.qpos[e, : n_dec * k]
        graphs = None
        if actor.n_rounds:
            graphs = np.repeat(res.graphs[e, :n_dec], k, axis=0)
        text = {"step": np.repeat(np.arange(1, n_dec + 1), k)}
        if "ball_touched" in res.extras:
            text["goal"] = np.zeros(n_dec * k, int)
            if res.metrics["success"][e] > 0:
                text["goal"][-1] = 1
        if "n_arrived" in res.extras:
            text["arrived"] = np.repeat(res.extras["n_arrived"][e, :n_dec].astype(int), k)
        prey = np.repeat(res.extras["prey"][e, :n_dec], k, axis=0) if "prey" in res.extras else None
        vision = float(res.extras["vision_radius"][e, 0]) if "vision_radius" in res.extras else None
        recs.append(
            render.Recording(
                qpos=qpos,
                task=env.name,
                graphs=graphs,
                agent_robot=np.asarray(env.agent_robot),
                text=text,
                vision_radius=vision,
                prey_xy=prey,
            )
        )
    return recs


def render_to_file(
    out: str,
    run: str | None = None,
    policy: str = "run",
    task: str | None = None,
    episodes: int = 1,
    camera: str = "top",
    width: int | None = None,
    height: int | None = None,
    seed: int = 0,
    deterministic: bool = False,
    trails: bool = False,
    fmt: str | None = None,
    progress: bool = True,
    stride: int = 1,
    task_overrides: dict | None = None,
    details: bool = False,
):
    """The `magic-mj render` / `demo` pipeline; returns the written path, or with `details`
    {"out", "episodes", "frames", "rollout_s", "render_s", "frames_per_s"} (frames/s of the
    rendering and writing, the rollout apart). Tiles are `width` x `height` pixels; by default
    640 x 480 for one episode and 480 x 360 each when several are tiled (0.56x the pixels to
    rasterize per episode, a 960 x 720 video for four)."""
    import time

    render.check_writable(out, fmt)
    default = DEFAULT_SIZE if episodes == 1 else DEFAULT_TILE_SIZE
    width, height = width or default[0], height or default[1]
    for name, value in (("episodes", episodes), ("stride", stride), ("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    t0 = time.perf_counter()
    env, actor = _actor_for(policy, run, task, deterministic, task_overrides)
    _check_renderable(env)
    if camera not in render.camera_names(env.scene.model):
        raise ValueError(
            f"unknown camera {camera!r}; valid cameras: {', '.join(render.camera_names(env.scene.model))}"
        )
    recs = record_episodes(env, actor, episodes, seed)
    t1 = time.perf_counter()
    path = render.render_episodes(env.scene, recs, out, width=width, height=height, camera=camera, fmt=fmt,
                                  progress=progress, trails=trails, stride=stride)  # fmt: skip
    t2 = time.perf_counter()
    if not details:
        return path
    frames = max(-(-len(r) // stride) for r in recs)
    return {"out": str(path), "episodes": episodes, "frames": frames, "rollout_s": round(t1 - t0, 2),
            "render_s": round(t2 - t1, 2), "frames_per_s": round(frames * len(recs) / max(t2 - t1, 1e-9), 2)}  # fmt: skip
