"""Replay recorded episodes through MuJoCo's offscreen renderer, and render them to a video file.

A `Recording` holds one episode on the host: the qpos of every control step, and optionally the
communication graphs of the policy, per-step text (score, steps) and pursuit overlays. An
`EpisodeRenderer` sets each qpos into a CPU `MjData`, computes positions and cameras
(`mj_kinematics`, `mj_camlight`; a replay needs no dynamics), lets MuJoCo build the scene for a
named camera, adds the overlays (`magic_mj.overlays`: communication arrows, trails, pursuit rings,
the text strip above the 3-D view) and renders. `render_episodes` writes one episode, or K tiled,
with `magic_mj.media` (MP4 / GIF writing, tiling; its names are re-exported here).

Speed: on a CPU (Mesa llvmpipe) the rasterizer dominates. The default `quality="fast"` renders
without multisampling and with coarser tessellation of curved geoms, and vision rings are GL lines
(a ring of 48 capsules per robot cost more than the whole scene); docs/rendering.md gives frames/s.

Headless GL: MuJoCo picks its OpenGL backend from MUJOCO_GL once, when `mujoco` is first
imported. This module therefore imports `mujoco` lazily (importing it has no side effects) and
offers `ensure_headless_gl()`, which a command line entry point calls before anything imports
`mujoco`.

Frame rate: a Recording carries one frame per control step (`dt` = `robot.CONTROL_DT` = 0.033 s,
also when the policy decides only every k control steps), so the default video rate is real time,
1 / 0.033 = 30.303 fps (`DEFAULT_FPS`); with `stride` k every k-th control step is rendered and the
video plays at 1 / (k dt), still real time.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import warnings
import weakref
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from magic_mj import overlays, robot
from magic_mj.media import (  # noqa: F401  (the video side, re-exported for older callers)
    DEFAULT_FPS,
    VIDEO_FORMATS,
    OutputPathError,
    check_writable,
    grid_shape,
    tile,
    tile_frame,
    video_format,
    write_video,
)

QUALITIES = ("fast", "full")

_ARENA_MARGIN = 0.12
"""m around robot.ARENA_BOUNDS that the fitted top view keeps visible: the robot walls
(scene.ROBOT_WALL_MARGIN = 0.08 m outside the boundary, 2 x scene.WALL_RADIUS = 0.02 m thick), the
goal boxes, and 0.02 m of floor beyond."""

ROUND_RGBA = overlays.ROUND_RGBA

if TYPE_CHECKING:
    import mujoco

    from magic_mj.scene import Scene


# --- headless GL ---------------------------------------------------------------------------------


def ensure_headless_gl() -> str:
    """Select a headless OpenGL backend when nothing else was chosen; return the backend in use.

    Sets MUJOCO_GL=egl on Linux when MUJOCO_GL is unset and there is no DISPLAY or
    WAYLAND_DISPLAY (GPU EGL on the NVIDIA machines, Mesa EGL on the CPU). MuJoCo reads MUJOCO_GL
    once, when `mujoco` is first imported, so call this before anything imports `mujoco`; if it
    changes the variable too late it warns.
    """
    if (
        "MUJOCO_GL" not in os.environ
        and sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
    ):
        os.environ["MUJOCO_GL"] = "egl"
        if "mujoco" in sys.modules:
            warnings.warn(
                "ensure_headless_gl() set MUJOCO_GL=egl after mujoco was imported; MuJoCo keeps the "
                "backend it chose at import. Call it before importing mujoco, or export MUJOCO_GL=egl.",
                RuntimeWarning,
                stacklevel=2,
            )
    return os.environ.get("MUJOCO_GL", "glfw")


_GL_HELP = (
    "On a machine without a display set MUJOCO_GL=egl (NVIDIA driver or Mesa EGL: apt install "
    "libegl1 libgl1 libegl-mesa0) or MUJOCO_GL=osmesa (CPU only: apt install libosmesa6) in the "
    "environment before Python starts; MuJoCo chooses its OpenGL backend when it is imported."
)


# --- the recording -------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Recording:
    """One episode, on the host, ready to render. Arrays are converted to numpy on construction.

    T is the number of frames (control steps), n_agents the number of learning agents.
    """

    qpos: np.ndarray
    """[T, nq] the scene's qpos at every control step."""
    task: str = ""
    """Task name shown in the text strip."""
    graphs: np.ndarray | None = None
    """[T, rounds, n_agents, n_agents] (or [T, n_agents, n_agents] for one round) communication
    graphs in [0, 1]: g[l, i, j] > 0 means agent j sends to agent i in round l, the value its
    strength (hard graphs are 0/1). None draws no edges."""
    agent_robot: np.ndarray | None = None
    """[n_agents] robot index each learning agent drives (-1: a padding agent, never drawn).
    None: agent k drives robot k."""
    text: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Per-step text fields, name -> [T] or [T, k] array (e.g. {"score": [T, 2], "steps": [T]});
    a row of k values is shown as "a-b"."""
    vision_radius: float | None = None
    """m; draws a vision ring of this radius around every blue robot (pursuit)."""
    prey_xy: np.ndarray | None = None
    """[T, 2] or [2] (stationary) prey position, drawn as a green disc (pursuit)."""
    dt: float = robot.CONTROL_DT
    """s between frames (time label, default video fps = 1 / dt)."""

    def __post_init__(self) -> None:
        qpos = np.asarray(self.qpos, np.float64)
        if qpos.ndim != 2 or qpos.shape[0] < 1:
            raise ValueError(f"qpos must be [T, nq] with T >= 1, got shape {qpos.shape}")
        t = qpos.shape[0]
        object.__setattr__(self, "qpos", qpos)
        if self.graphs is not None:
            g = np.asarray(self.graphs, np.float32)
            if g.ndim == 3:
                g = g[:, None]
            if g.ndim != 4 or g.shape[0] != t or g.shape[2] != g.shape[3]:
                raise ValueError(
                    f"graphs must be [T={t}, rounds, n_agents, n_agents], got {np.shape(self.graphs)}"
                )
            object.__setattr__(self, "graphs", g)
        if self.agent_robot is not None:
            object.__setattr__(self, "agent_robot", np.asarray(self.agent_robot, np.int64).reshape(-1))
            if self.graphs is not None and self.agent_robot.shape[0] != self.graphs.shape[2]:
                raise ValueError(
                    f"agent_robot has {self.agent_robot.shape[0]} agents, graphs {self.graphs.shape[2]}"
                )
        text = {}
        for name, values in dict(self.text).items():
            arr = np.asarray(values)
            if arr.ndim < 1 or arr.shape[0] != t:
                raise ValueError(f"text field {name!r} must have T={t} rows, got shape {arr.shape}")
            text[name] = arr
        object.__setattr__(self, "text", text)
        if self.prey_xy is not None:
            prey = np.asarray(self.prey_xy, np.float64)
            if prey.shape == (2,):
                prey = np.broadcast_to(prey, (t, 2))
            if prey.shape != (t, 2):
                raise ValueError(f"prey_xy must be [2] or [T={t}, 2], got {np.shape(self.prey_xy)}")
            object.__setattr__(self, "prey_xy", prey)
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")

    def __len__(self) -> int:
        return self.qpos.shape[0]

    @property
    def n_rounds(self) -> int:
        return 0 if self.graphs is None else self.graphs.shape[1]

    def robot_of_agent(self) -> np.ndarray:
        """[n_agents] robot index per agent (-1 for padding)."""
        if self.agent_robot is not None:
            return self.agent_robot
        n = 0 if self.graphs is None else self.graphs.shape[2]
        return np.arange(n)


# --- camera projection ---------------------------------------------------------------------------


def _camera_id(model: mujoco.MjModel, camera: str) -> int:
    import mujoco

    names = camera_names(model)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) else -1
    if cam < 0:
        raise ValueError(f"unknown camera {camera!r}; the scene's cameras are {names}")
    return cam


def camera_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """Names of the cameras defined in `model`."""
    return tuple(model.camera(i).name for i in range(model.ncam))


def _orthographic(model: mujoco.MjModel, cam: int) -> bool:
    import mujoco

    return int(model.cam_projection[cam]) == int(mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC)


def project_to_pixels(
    model: mujoco.MjModel, data: mujoco.MjData, camera_name: str, xyz, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Project world points to pixel coordinates of a `width` x `height` image of a named camera.

    xyz: [..., 3] metres. Returns (u, v), each [...]: u the column from the left edge, v the row
    from the top edge, in pixels (pixel (r, c) covers [c, c+1) x [r, r+1)); NaN for points
    behind a perspective camera. Needs `data.cam_xpos` / `data.cam_xmat` (call `mj_forward`).
    A MuJoCo camera looks along its -z axis with +x right and +y up; `fovy` is the vertical
    field of view in degrees (for an orthographic camera, the vertical extent in metres).
    """
    cam = _camera_id(model, camera_name)
    p = np.asarray(xyz, np.float64)
    rot = np.asarray(data.cam_xmat[cam], np.float64).reshape(3, 3)  # columns: camera axes in world
    local = (p - np.asarray(data.cam_xpos[cam])) @ rot  # [..., 3] in camera coordinates
    fovy = float(model.cam_fovy[cam])
    if _orthographic(model, cam):
        f = height / fovy
        x, y = local[..., 0] * f, local[..., 1] * f
    else:
        f = 0.5 * height / math.tan(math.radians(fovy) / 2)
        depth = -local[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(depth > 0, depth, np.nan)
            x, y = f * local[..., 0] / depth, f * local[..., 1] / depth
    return width / 2 + x, height / 2 - y


# --- the renderer --------------------------------------------------------------------------------


def _fit_top_fovy(model: mujoco.MjModel, cam: int, aspect: float) -> float | None:
    """The vertical fov (deg) at which a downward camera sees the whole arena, or None if it
    does not look straight down."""
    axis = np.asarray(model.cam_mat0[cam]).reshape(3, 3)[:, 2]  # camera +z (it looks along -z)
    if axis[2] < 0.999 or _orthographic(model, cam):
        return None
    x0, x1, y0, y1 = robot.ARENA_BOUNDS
    pos = np.asarray(model.cam_pos[cam])
    half_x = max(x1 - pos[0], pos[0] - x0) + _ARENA_MARGIN
    half_y = max(y1 - pos[1], pos[1] - y0) + _ARENA_MARGIN
    return math.degrees(2 * math.atan(max(half_y, half_x / aspect) / pos[2]))


class EpisodeRenderer:
    """Replays `Recording`s of one scene through `mujoco.Renderer` into uint8 RGB frames.

    Frames are `height` x `width` x 3; with `text` the top `strip_height` rows are the text
    strip and the 3-D view is the `height - strip_height` rows below it.

    Args:
      scene: the `magic_mj.scene.Scene` the recordings come from.
      width, height: frame size in pixels.
      camera: a camera of the scene ("top" or "perspective"); others raise ValueError.
      trails: draw the last `trail_length` positions of each robot and the ball.
      edges: draw the recordings' communication graphs.
      text: draw the text strip.
      fit_top: widen a straight-down camera's fov (never narrow it) so the whole arena fits the
        view's aspect ratio (the asset's "top" camera is framed for 16:9).
      edge_threshold: edges of weight below this are not drawn.
      quality: "fast" (default) renders without multisampling and with coarser tessellation of
        curved geoms (12 slices, 6 stacks), about 3-10x faster on a CPU renderer (Mesa llvmpipe)
        at a small cost in edge smoothness; "full" keeps the model's visual settings (4x MSAA,
        28 x 16 tessellation).
    """

    def __init__(
        self,
        scene: Scene,
        width: int = 640,
        height: int = 480,
        camera: str = "top",
        trails: bool = False,
        edges: bool = True,
        text: bool = True,
        *,
        trail_length: int = 30,
        fit_top: bool = True,
        edge_threshold: float = 0.05,
        quality: str = "fast",
    ):
        import mujoco

        if quality not in QUALITIES:
            raise ValueError(f"unknown render quality {quality!r}; choose one of {QUALITIES}")

        self.scene = scene
        self.width, self.height = int(width), int(height)
        self.camera = camera
        self.trails, self.edges, self.text = trails, edges, text
        self.trail_length = int(trail_length)
        self.edge_threshold = float(edge_threshold)
        self.strip_height = max(14, 2 * round(self.height * 0.025)) if text else 0
        self.view_height = self.height - self.strip_height
        if self.width < 16 or self.view_height < 16:
            raise ValueError(
                f"frame {self.width}x{self.height} is too small (the 3-D view needs >= 16x16 pixels)"
            )
        # A private copy of the model: the offscreen buffer and the fitted top fov are rendering
        # choices that must not leak into the scene's (cached, shared) model.
        model = _copy_model(scene.model)
        self._cam = _camera_id(model, camera)
        if fit_top:
            fovy = _fit_top_fovy(model, self._cam, self.width / self.view_height)
            if fovy is not None and fovy > model.cam_fovy[self._cam]:
                model.cam_fovy[self._cam] = fovy
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.view_height)
        if quality == "fast":
            # What a CPU rasterizer pays for most (docs/rendering.md).
            model.vis.quality.offsamples = 0
            model.vis.quality.numslices = min(int(model.vis.quality.numslices), 12)
            model.vis.quality.numstacks = min(int(model.vis.quality.numstacks), 6)
        self.quality = quality
        self.model = model
        self.data = mujoco.MjData(model)
        try:
            self._renderer = mujoco.Renderer(model, height=self.view_height, width=self.width)
        except Exception as err:  # FatalError, ImportError, EGL/GLFW errors: all mean "no GL context"
            raise RuntimeError(
                f"cannot create an OpenGL context for offscreen rendering "
                f"(MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): {type(err).__name__}: {err}. {_GL_HELP}"
            ) from None
        # Free the GL context at interpreter exit at the latest, while the modules that
        # Renderer.close needs still exist (a plain __del__ then prints a TypeError).
        self._finalizer = weakref.finalize(self, self._renderer.close)
        self._option = mujoco.MjvOption()
        self._overlays = overlays.SceneOverlays(scene)
        self._strip = overlays.TextStrip(self.width, self.strip_height) if text else None

    # context management ---------------------------------------------------------------------------
    def close(self) -> None:
        """Free the OpenGL context (also done at garbage collection and interpreter exit)."""
        self._finalizer()

    def __enter__(self) -> EpisodeRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # geometry helpers -----------------------------------------------------------------------------
    def pixel(self, xyz) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) frame pixel coordinates of world points `xyz` [..., 3] for the last rendered
        frame (the text strip's rows included in v)."""
        u, v = project_to_pixels(self.model, self.data, self.camera, xyz, self.width, self.view_height)
        return u, v + self.strip_height

    # rendering ------------------------------------------------------------------------------------
    def _check(self, rec: Recording) -> None:
        if rec.qpos.shape[1] != self.model.nq:
            raise ValueError(
                f"recording has qpos of size {rec.qpos.shape[1]}, the scene has nq={self.model.nq}"
            )
        robots = rec.robot_of_agent()
        if robots.size and robots.max() >= self.scene.n_robots:
            raise ValueError(f"agent_robot {robots.tolist()} names a robot >= n_robots={self.scene.n_robots}")

    def render_frame(self, rec: Recording, t: int) -> np.ndarray:
        """Frame `t` of `rec`: [height, width, 3] uint8."""
        import mujoco

        self._check(rec)
        self.data.qpos[:] = rec.qpos[t]
        # Positions and cameras are all a replay needs: no collision detection or dynamics.
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self._renderer.update_scene(self.data, camera=self._cam, scene_option=self._option)
        self._overlays.draw(self._renderer.scene, rec, t, self.trails, self.edges, self.trail_length,
                            self.edge_threshold)  # fmt: skip
        view = self._renderer.render()
        if self._strip is None:
            return view
        frame = np.empty((self.height, self.width, 3), np.uint8)
        frame[self.strip_height :] = view
        self._strip.draw(frame, rec, t, legend=self.edges)
        return frame

    def iter_frames(self, rec: Recording, stride: int = 1, progress: bool = False) -> Iterator[np.ndarray]:
        """Frames 0, stride, 2 stride, ... of `rec`, one [height, width, 3] uint8 array at a time."""
        self._check(rec)
        steps = range(0, len(rec), stride)
        bar = _progress(len(steps), progress, f"render {rec.task or 'episode'}")
        try:
            for t in steps:
                yield self.render_frame(rec, t)
                bar.update(1)
        finally:
            bar.close()

    def render(self, rec: Recording, stride: int = 1, progress: bool = False) -> np.ndarray:
        """All frames of `rec` (every `stride`-th): [ceil(T / stride), height, width, 3] uint8."""
        return np.stack(list(self.iter_frames(rec, stride, progress)))


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.copy(model)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame")


# --- one call: episodes -> video -----------------------------------------------------------------


def render_episodes(
    scene: Scene,
    recordings: Recording | Sequence[Recording],
    path: str | os.PathLike,
    *,
    width: int = 640,
    height: int = 480,
    camera: str = "top",
    fps: float | None = None,
    stride: int = 1,
    fmt: str | None = None,
    progress: bool = True,
    gap: int = 4,
    **renderer_kwargs: Any,
) -> Path:
    """Render one episode, or K episodes tiled in a near-square grid (each tile `width` x
    `height`), to `path`. The path is checked before any rendering. fps defaults to real time,
    1 / (dt * stride). `renderer_kwargs` go to `EpisodeRenderer` (trails, edges, text, ...)."""
    p = check_writable(path, fmt)
    recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
    if not recs:
        raise ValueError("render_episodes() needs at least one recording")
    if fps is None:
        fps = round(1.0 / (recs[0].dt * stride), 3)
    with EpisodeRenderer(scene, width=width, height=height, camera=camera, **renderer_kwargs) as r:
        if len(recs) == 1:
            return write_video(p, r.iter_frames(recs[0], stride, progress), fps=fps, fmt=fmt)
        return write_video(p, _tiled_frames(r, recs, stride, gap, progress), fps=fps, fmt=fmt)


def _tiled_frames(r: EpisodeRenderer, recs: Sequence[Recording], stride: int, gap: int, progress: bool):
    """Tiled frames, one at a time (memory of one frame per episode, not of whole episodes); an
    episode that has ended holds its last frame, rendered once."""
    for rec in recs:
        r._check(rec)
    n_out = max(-(-len(rec) // stride) for rec in recs)
    last: dict[int, np.ndarray] = {}
    bar = _progress(n_out, progress, f"render {len(recs)} x {recs[0].task or 'episode'}")
    try:
        for i in range(n_out):
            tiles = []
            for k, rec in enumerate(recs):
                if i * stride < len(rec):
                    tiles.append(r.render_frame(rec, i * stride))
                else:
                    if k not in last:
                        last[k] = r.render_frame(rec, ((len(rec) - 1) // stride) * stride)
                    tiles.append(last[k])
            yield tile_frame(tiles, gap)
            bar.update(1)
    finally:
        bar.close()
