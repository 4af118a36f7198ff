"""Run a policy (trained run, scripted or random) and write its episodes as a video.

`record_episodes` rolls out K episodes and turns them into `render.Recording`s with one frame per
0.033 s control step and the communication graph of each decision held over its control steps;
`render_to_file` renders them (tiled when K > 1) with `render.render_episodes`.
"""

from __future__ import annotations

import numpy as np

from magic_mj import evaluate, render


def _actor_for(policy: str, run: str | None, task: str | None, deterministic: bool):
    from magic_mj import runs

    env, _, make_actor = runs.policy_source(policy, run, task)
    return env, make_actor(deterministic)


def record_episodes(env, actor, episodes: int, seed: int = 0) -> list[render.Recording]:
    """K episodes of `actor` on `env` as Recordings (robot tasks only)."""
    if not hasattr(env, "scene"):
        raise ValueError(f"{env.name} has no robot scene to render; rendering covers soccer and pursuit tasks")
    res = evaluate.run_episodes(env, actor, episodes, batch=episodes, seed=seed, record=True)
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
        prey = None
        if "prey" in res.extras:
            prey = np.repeat(res.extras["prey"][e, :n_dec], k, axis=0)
        vision = getattr(getattr(env, "cfg", None), "vision_radius", None) if prey is not None else None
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
    width: int = 640,
    height: int = 480,
    seed: int = 0,
    deterministic: bool = False,
    trails: bool = False,
    fmt: str | None = None,
    progress: bool = True,
):
    """The `magic-mj render` / `demo` pipeline; returns the written path."""
    render.check_writable(out, fmt)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    env, actor = _actor_for(policy, run, task, deterministic)
    if hasattr(env, "scene") and camera not in render.camera_names(env.scene.model):
        raise ValueError(f"unknown camera {camera!r}; valid cameras: {', '.join(render.camera_names(env.scene.model))}")
    recs = record_episodes(env, actor, episodes, seed)
    return render.render_episodes(
        env.scene, recs, out, width=width, height=height, camera=camera, fmt=fmt, progress=progress, trails=trails
    )
