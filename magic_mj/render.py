"""Replay recorded episodes through MuJoCo's offscreen renderer and write them as MP4 or GIF.

A `Recording` holds one episode on the host: the qpos of every control step, and optionally the
communication graphs of the policy, per-step text (score, steps) and pursuit overlays. An
`EpisodeRenderer` sets each qpos into a CPU `MjData`, runs `mj_forward`, lets MuJoCo build the
scene for a named camera and then appends user geoms to `renderer.scene` before `render()`:

- communication edges as 3-D arrows from sender to receiver robot (arrowhead at the receiver),
  one colour per round (`ROUND_RGBA`), shaft width and opacity growing with the edge weight, each
  round offset sideways (to the right of its direction) so rounds and the two directions of a
  pair never overlap; being scene geoms they are correct under every camera;
- optional trails (recent robot and ball positions as small fading discs on the floor);
- pursuit overlays: a vision ring around each blue robot and the prey as a green disc.

A text strip (task, time in s, per-step text fields, a legend of round colours) is drawn with
PIL *above* the 3-D view, so it never covers the arena; the frame keeps the requested size.

Headless GL: MuJoCo picks its OpenGL backend from MUJOCO_GL once, when `mujoco` is first
imported. This module therefore imports `mujoco` lazily (importing it has no side effects) and
offers `ensure_headless_gl()`, which a command line entry point calls before anything imports
`mujoco`.

Frame rate: a Recording carries one frame per control step (`dt` = `robot.CONTROL_DT` = 0.033 s,
also when the policy decides only every k control steps), so the default video rate is
1 / 0.033 = 30.303 fps (`DEFAULT_FPS`, rounded to 3 decimals; ffmpeg stores it as the rational
30303/1000) and video time is real time. GIF delays come in 10 ms units; `write_video` alternates
30 and 40 ms delays so that a GIF also plays in real time on average.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import tempfile
import warnings
import weakref
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from magic_mj import robot

if TYPE_CHECKING:
    import mujoco

    from magic_mj.scene import Scene

DEFAULT_FPS = round(1.0 / robot.CONTROL_DT, 3)
"""Video frames per second for one frame per control step: 30.303 (real time)."""

ROUND_RGBA = (
    (1.00, 0.80, 0.00, 1.0),  # round 1: yellow
    (0.65, 0.10, 0.90, 1.0),  # round 2: purple
    (0.00, 0.80, 0.80, 1.0),  # round 3: cyan
    (0.15, 0.15, 0.15, 1.0),  # round 4: near black
    (1.00, 0.40, 0.70, 1.0),  # round 5: pink
)
"""Edge colour of each communication round (cycled beyond 5); none is a team, ball or prey colour."""

VIDEO_FORMATS = ("mp4", "gif")

_EDGE_Z = 0.085
"""m, height of round 1's arrows: above the robots' shells (0.07) and noses (0.076)."""
_EDGE_DZ = 0.004
"""m, extra height per round so later rounds are drawn on top."""
_EDGE_WIDTH = (0.003, 0.009)
"""m, arrow capsule radius at weight 0 and 1."""
_HEAD_LENGTH = 0.06
"""m, length of the two barbs of an arrowhead."""
_HEAD_ANGLE = math.radians(28)
"""Angle between a barb and the shaft: the head spreads 0.028 m to each side."""
_EDGE_OFFSET = (0.02, 0.03)
"""m, sideways offset of round 1 and the step per round: opposite directions of a pair (0.04 m
apart) and successive rounds (0.03 m) sit side by side, a head clear of the neighbouring shaft."""
_ROBOT_RADIUS = robot.ROBOT_DIAMETER / 2
_ARENA_MARGIN = 0.06
"""m around robot.ARENA_BOUNDS that the fitted top view keeps visible (walls, goal boxes)."""
_TRAIL_RADIUS = 0.008
_RING_SEGMENTS = 48
_RING_RADIUS = 0.003


class OutputPathError(OSError):
    """The video output path cannot be written (missing directory, a directory, no permission)."""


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


def _rgba(rgba, alpha: float | None = None) -> np.ndarray:
    out = np.asarray(rgba, np.float32).copy()
    if alpha is not None:
        out[3] = alpha
    return out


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
    ):
        import mujoco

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
        self._font = None
        self._robot_adr = np.asarray(scene.robot_qpos_adr)
        self._ball_adr = int(scene.ball_qpos_adr)
        self._team = np.asarray(scene.team)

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

    def _robot_xy(self, qpos: np.ndarray) -> np.ndarray:
        """[..., n_robots, 2] robot positions from qpos [..., nq] (planar x, y or free joint x, y)."""
        return np.stack([qpos[..., self._robot_adr], qpos[..., self._robot_adr + 1]], axis=-1)

    def _new_geom(self, scn: mujoco.MjvScene):
        if scn.ngeom >= scn.maxgeom:
            return None
        geom = scn.geoms[scn.ngeom]
        scn.ngeom += 1
        return geom

    def _add_connector(self, scn, kind: int, width: float, p0, p1, rgba, emission: float = 0.0) -> None:
        import mujoco

        geom = self._new_geom(scn)
        if geom is None:
            return
        mujoco.mjv_initGeom(geom, kind, np.zeros(3), np.zeros(3), np.eye(3).reshape(-1), _rgba(rgba))
        mujoco.mjv_connector(geom, kind, width, np.asarray(p0, np.float64), np.asarray(p1, np.float64))
        geom.emission = emission
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _add_disc(self, scn, xy, radius: float, z: float, rgba, half_height: float = 0.001) -> None:
        import mujoco

        geom = self._new_geom(scn)
        if geom is None:
            return
        mujoco.mjv_initGeom(
            geom,
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            np.array([radius, half_height, 0.0]),
            np.array([xy[0], xy[1], z]),
            np.eye(3).reshape(-1),
            _rgba(rgba),
        )
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR

    def _draw_edges(self, scn, rec: Recording, t: int, robot_xy: np.ndarray) -> None:
        robots = rec.robot_of_agent()
        n_robots = robot_xy.shape[0]
        for rnd in range(rec.n_rounds):
            g = rec.graphs[t, rnd]
            color = ROUND_RGBA[rnd % len(ROUND_RGBA)]
            z = _EDGE_Z + _EDGE_DZ * rnd
            offset = _EDGE_OFFSET[0] + _EDGE_OFFSET[1] * rnd
            recv, send = np.nonzero(g >= self.edge_threshold)
            for i, j in zip(recv.tolist(), send.tolist(), strict=True):
                ri, rj = int(robots[i]), int(robots[j])
                if i == j or ri < 0 or rj < 0 or ri >= n_robots or rj >= n_robots or ri == rj:
                    continue
                w = float(np.clip(g[i, j], 0.0, 1.0))
                a, b = robot_xy[rj], robot_xy[ri]  # sender -> receiver
                d = b - a
                dist = float(np.hypot(*d))
                if dist < 1e-6:
                    continue
                u = d / dist
                # Start at the sender's rim and end the head at the receiver's rim; robots that
                # almost touch get a short arrow between their centres instead.
                trim = _ROBOT_RADIUS if dist > 2 * _ROBOT_RADIUS + 0.03 else 0.25 * dist
                side = np.array([u[1], -u[0]]) * offset  # to the right of the direction
                p0 = np.r_[a + u * trim + side, z]
                p1 = np.r_[b - u * trim + side, z]
                width = _EDGE_WIDTH[0] + (_EDGE_WIDTH[1] - _EDGE_WIDTH[0]) * w
                self._add_arrow(scn, p0, p1, width, _rgba(color, 0.35 + 0.65 * w))

    def _add_arrow(self, scn, p0: np.ndarray, p1: np.ndarray, width: float, rgba: np.ndarray) -> None:
        """A horizontal arrow from p0 to p1 (xyz): a capsule shaft and a chevron head of two capsule
        barbs at p1. Built from capsules because MuJoCo 4.0.1 draws an mjGEOM_ARROW connector at
        half its from-to length, and capsules keep one look under every camera."""
        import mujoco

        capsule = mujoco.mjtGeom.mjGEOM_CAPSULE
        d = p1[:2] - p0[:2]
        length = float(np.hypot(*d))
        u = d / length
        head = min(_HEAD_LENGTH, 0.5 * length)
        self._add_connector(scn, capsule, width, p0, p1, rgba, emission=0.5)
        c, s = math.cos(_HEAD_ANGLE), math.sin(_HEAD_ANGLE)
        for sign in (1.0, -1.0):
            back = np.array([-(c * u[0] - sign * s * u[1]), -(sign * s * u[0] + c * u[1])]) * head
            self._add_connector(scn, capsule, width, p1, np.r_[p1[:2] + back, p1[2]], rgba, emission=0.5)

    def _draw_trails(self, scn, rec: Recording, t: int) -> None:
        from magic_mj.scene import BALL_RGBA, TEAM_RGBA

        lo = max(0, t - self.trail_length)
        if lo == t:
            return
        hist = rec.qpos[lo:t]  # [k, nq], oldest first
        xy = self._robot_xy(hist)  # [k, n_robots, 2]
        fade = np.linspace(0.15, 0.6, hist.shape[0])
        colors = [TEAM_RGBA["blue"], TEAM_RGBA["red"]]
        for r in range(xy.shape[1]):
            for k in range(hist.shape[0]):
                self._add_disc(scn, xy[k, r], _TRAIL_RADIUS, 0.002, _rgba(colors[self._team[r]], fade[k]))
        if self._ball_adr >= 0:
            bxy = hist[:, self._ball_adr : self._ball_adr + 2]
            for k in range(hist.shape[0]):
                self._add_disc(scn, bxy[k], 0.6 * _TRAIL_RADIUS, 0.002, _rgba(BALL_RGBA, fade[k]))

    def _draw_pursuit(self, scn, rec: Recording, t: int, robot_xy: np.ndarray) -> None:
        import mujoco

        from magic_mj.scene import PREY_RGBA, TEAM_RGBA

        if rec.vision_radius is not None:
            rad = float(rec.vision_radius)
            ang = np.linspace(0, 2 * np.pi, _RING_SEGMENTS + 1)
            ring = np.stack([np.cos(ang), np.sin(ang)], 1) * rad  # [segments + 1, 2]
            for r in np.nonzero(self._team == 0)[0]:
                c = robot_xy[r]
                self._add_disc(scn, c, rad, 0.0015, _rgba(TEAM_RGBA["blue"], 0.08))
                for k in range(_RING_SEGMENTS):
                    self._add_connector(
                        scn,
                        mujoco.mjtGeom.mjGEOM_CAPSULE,
                        _RING_RADIUS,
                        np.r_[c + ring[k], 0.003],
                        np.r_[c + ring[k + 1], 0.003],
                        _rgba(TEAM_RGBA["blue"], 0.7),
                    )
        if rec.prey_xy is not None:
            self._add_disc(scn, rec.prey_xy[t], _ROBOT_RADIUS, 0.004, PREY_RGBA, half_height=0.004)

    # text -----------------------------------------------------------------------------------------
    def _text_line(self, rec: Recording, t: int) -> str:
        parts = [rec.task] if rec.task else []
        parts.append(f"t = {t * rec.dt:6.2f} s")
        for name, values in rec.text.items():
            parts.append(f"{name} {_format_value(values[t])}")
        return "   ".join(parts)

    def _draw_strip(self, frame: np.ndarray, rec: Recording, t: int) -> None:
        from PIL import Image, ImageDraw, ImageFont

        if self._font is None:
            try:
                self._font = ImageFont.load_default(size=max(8, int(self.strip_height * 0.7)))
            except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
                self._font = ImageFont.load_default()
        h = self.strip_height
        strip = Image.new("RGB", (self.width, h), (28, 28, 32))
        draw = ImageDraw.Draw(strip)
        pad = max(2, h // 6)
        draw.text((pad, h / 2), self._text_line(rec, t), fill=(240, 240, 240), font=self._font, anchor="lm")
        if self.edges and rec.n_rounds:
            # Legend, right-aligned: a swatch per round in its edge colour.
            x = self.width - pad
            for rnd in reversed(range(rec.n_rounds)):
                label = f"r{rnd + 1}"
                x -= int(draw.textlength(label, font=self._font))
                draw.text((x, h / 2), label, fill=(240, 240, 240), font=self._font, anchor="lm")
                sw = h // 2
                x -= sw + 2
                rgb = tuple(int(255 * c) for c in ROUND_RGBA[rnd % len(ROUND_RGBA)][:3])
                draw.rectangle([x, (h - sw) // 2, x + sw, (h + sw) // 2], fill=rgb)
                x -= pad
        frame[:h] = np.asarray(strip)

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
        mujoco.mj_forward(self.model, self.data)
        self._renderer.update_scene(self.data, camera=self._cam, scene_option=self._option)
        scn = self._renderer.scene
        robot_xy = self._robot_xy(rec.qpos[t])
        if self.trails:
            self._draw_trails(scn, rec, t)
        if rec.vision_radius is not None or rec.prey_xy is not None:
            self._draw_pursuit(scn, rec, t, robot_xy)
        if self.edges and rec.graphs is not None:
            self._draw_edges(scn, rec, t, robot_xy)
        view = self._renderer.render()
        if not self.text:
            return view
        frame = np.empty((self.height, self.width, 3), np.uint8)
        frame[self.strip_height :] = view
        self._draw_strip(frame, rec, t)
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


def _format_value(value) -> str:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return _format_scalar(arr.item())
    return "-".join(_format_scalar(v) for v in arr.reshape(-1).tolist())


def _format_scalar(v) -> str:
    if isinstance(v, float):
        return str(int(v)) if v.is_integer() else f"{v:.3g}"
    return str(v)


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


# --- tiling --------------------------------------------------------------------------------------


def grid_shape(k: int) -> tuple[int, int]:
    """(rows, cols) of a near-square grid for k tiles: cols = ceil(sqrt(k)), rows = ceil(k / cols)."""
    if k < 1:
        raise ValueError(f"need at least one tile, got {k}")
    cols = math.ceil(math.sqrt(k))
    return math.ceil(k / cols), cols


def tile(frames_list: Sequence[np.ndarray], gap: int = 0) -> np.ndarray:
    """Put K episodes side by side in one video.

    frames_list: K arrays [T_k, H, W, 3] of one frame size. Shorter episodes hold their last
    frame; empty grid cells and the `gap`-pixel separators are black.
    Returns [max T_k, rows * H + (rows - 1) gap, cols * W + (cols - 1) gap, 3].
    """
    if not frames_list:
        raise ValueError("tile() needs at least one episode")
    shapes = {tuple(f.shape[1:]) for f in frames_list}
    if len(shapes) != 1:
        raise ValueError(f"all episodes must have one frame size, got {sorted(shapes)}")
    h, w, c = shapes.pop()
    rows, cols = grid_shape(len(frames_list))
    t_max = max(f.shape[0] for f in frames_list)
    out = np.zeros((t_max, rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, c), frames_list[0].dtype)
    for k, frames in enumerate(frames_list):
        r, col = divmod(k, cols)
        y, x = r * (h + gap), col * (w + gap)
        n = frames.shape[0]
        out[:n, y : y + h, x : x + w] = frames
        out[n:, y : y + h, x : x + w] = frames[-1]
    return out


# --- video files ---------------------------------------------------------------------------------


def video_format(path: str | os.PathLike, fmt: str | None = None) -> str:
    """'mp4' or 'gif': `fmt` if given, else the path's suffix; anything else is a ValueError."""
    kind = (fmt or Path(path).suffix.lstrip(".")).lower()
    if kind not in VIDEO_FORMATS:
        raise ValueError(
            f"cannot tell the video format of {str(path)!r}; use a .mp4 or .gif path or fmt='mp4'|'gif'"
        )
    return kind


def check_writable(path: str | os.PathLike, fmt: str | None = None, make_parents: bool = False) -> Path:
    """Fail fast, before any rendering, if a video cannot be written to `path`; return it as a Path.

    Raises OutputPathError (an OSError) naming the path when its directory is missing (unless
    `make_parents`), is not a directory, or refuses a new file, or when the path is a directory;
    ValueError when the format is neither mp4 nor gif. Writability is tested by creating and
    removing a temporary file there (permission bits alone mislead, e.g. for root).
    """
    p = Path(path).expanduser()
    video_format(p, fmt)
    if p.is_dir():
        raise OutputPathError(f"cannot write video to {str(p)!r}: it is a directory")
    parent = p.parent
    if make_parents and not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputPathError(
                f"cannot write video to {str(p)!r}: cannot create {str(parent)!r}: {err}"
            ) from None
    if not parent.is_dir():
        what = "does not exist" if not parent.exists() else "is not a directory"
        raise OutputPathError(f"cannot write video to {str(p)!r}: the directory {str(parent)!r} {what}")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{p.name}.", suffix=".probe")
    except OSError as err:
        raise OutputPathError(f"cannot write video to {str(p)!r}: {err.strerror or err}") from None
    os.close(fd)
    os.unlink(probe)
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"cannot write video to {str(p)!r}: the existing file is not writable")
    return p


def _even(frame: np.ndarray) -> np.ndarray:
    """Pad a frame by one edge row/column where needed: h264 with yuv420p needs even sizes."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def _gif_durations(n: int, fps: float) -> list[int]:
    """Per-frame GIF delays in ms, multiples of 10 ms, whose running sum tracks n / fps."""
    ends = np.round(np.arange(1, n + 1) * 100.0 / fps) * 10  # frame end times, rounded to 10 ms
    durations = np.diff(np.r_[0.0, ends]).astype(int)
    return np.maximum(durations, 10).tolist()


def write_video(
    path: str | os.PathLike,
    frames: np.ndarray | Iterable[np.ndarray],
    fps: float = DEFAULT_FPS,
    fmt: str | None = None,
    crf: int = 20,
) -> Path:
    """Write uint8 RGB frames ([T, H, W, 3] or an iterable of [H, W, 3]) as an MP4 or a GIF.

    MP4: h264, yuv420p, odd sizes padded by one edge pixel, through mediapy with imageio-ffmpeg's
    ffmpeg binary (no system ffmpeg needed); frames may stream from a generator. GIF: Pillow,
    adaptive palette, looping, delays that keep real time on average. The file appears
    atomically: it is written to a temporary file in the same directory and then `os.replace`d.
    """
    p = check_writable(path, fmt)
    kind = video_format(p, fmt)
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=f".tmp.{kind}")
    os.close(fd)
    try:
        frames_iter = (np.asarray(f, np.uint8) for f in frames)
        if kind == "mp4":
            import imageio_ffmpeg
            import mediapy

            mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
            n = _write_mp4(tmp, frames_iter, fps, crf)
        else:
            n = _write_gif(tmp, frames_iter, fps)
        if n == 0:
            raise ValueError(f"no frames to write to {str(p)!r}")
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a video is meant to be shared
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def _write_mp4(tmp: str, frames: Iterator[np.ndarray], fps: float, crf: int) -> int:
    import mediapy

    count = 0

    def counted():
        nonlocal count
        for f in frames:
            count += 1
            yield _even(f)

    gen = counted()
    try:
        first = next(gen)
    except StopIteration:
        return 0
    with mediapy.VideoWriter(
        tmp, first.shape[:2], fps=fps, codec="h264", crf=crf, encoded_format="yuv420p"
    ) as w:
        w.add_image(first)
        for f in gen:
            w.add_image(f)
    return count


def _write_gif(tmp: str, frames: Iterator[np.ndarray], fps: float) -> int:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    if not images:
        return 0
    images[0].save(
        tmp,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=_gif_durations(len(images), fps),
        loop=0,
        optimize=False,
    )
    return len(images)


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
        frames = tile([r.render(rec, stride, progress) for rec in recs], gap=gap)
    return write_video(p, frames, fps=fps, fmt=fmt)
