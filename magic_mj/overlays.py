"""What a video draws on top of the MuJoCo scene: communication arrows, trails, pursuit rings, and
the text strip above the 3-D view.

`SceneOverlays` appends user geoms to an `mjvScene` after MuJoCo built it for a camera, so they are
drawn in 3-D and correct under every camera:
- communication edges as arrows from sender to receiver robot (arrowhead at the receiver), one
  colour per round (`ROUND_RGBA`), shaft width and opacity growing with the edge weight, each round
  offset sideways (to the right of its direction) so rounds and the two directions of a pair never
  overlap;
- trails (recent robot and ball positions as small fading discs on the floor);
- pursuit: a vision ring around each blue robot (GL lines: a ring of capsules costs ~100x more
  to rasterize on a CPU renderer) and the prey as a green disc.

`TextStrip` draws task, time, per-step text fields and a legend of round colours with PIL in a
strip above the 3-D view, so it never covers the arena.
"""

from __future__ import annotations

import math

import numpy as np

from magic_mj import robot

ROUND_RGBA = (
    (1.00, 0.80, 0.00, 1.0),  # round 1: yellow
    (0.65, 0.10, 0.90, 1.0),  # round 2: purple
    (0.00, 0.80, 0.80, 1.0),  # round 3: cyan
    (0.15, 0.15, 0.15, 1.0),  # round 4: near black
    (1.00, 0.40, 0.70, 1.0),  # round 5: pink
)
"""Edge colour of each communication round (cycled beyond 5); none is a team, ball or prey colour."""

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
_RING_WIDTH_PX = 1.5
"""pixels, line width of the vision rings."""


def _rgba(rgba, alpha: float | None = None) -> np.ndarray:
    out = np.asarray(rgba, np.float32).copy()
    if alpha is not None:
        out[3] = alpha
    return out


class SceneOverlays:
    """Overlay geoms of one scene (robot qpos addresses, the ball's, team of each robot)."""

    def __init__(self, scene):
        self._robot_adr = np.asarray(scene.robot_qpos_adr)
        self._ball_adr = int(scene.ball_qpos_adr)
        self._team = np.asarray(scene.team)

    def robot_xy(self, qpos: np.ndarray) -> np.ndarray:
        """[..., n_robots, 2] robot positions from qpos [..., nq] (planar x, y or free joint x, y)."""
        return np.stack([qpos[..., self._robot_adr], qpos[..., self._robot_adr + 1]], axis=-1)

    def draw(
        self, scn, rec, t: int, trails: bool, edges: bool, trail_length: int, edge_threshold: float
    ) -> None:
        """Every overlay of frame `t` of `rec` into `scn` (after mjv_updateScene)."""
        robot_xy = self.robot_xy(rec.qpos[t])
        if trails:
            self.draw_trails(scn, rec, t, trail_length)
        if rec.vision_radius is not None or rec.prey_xy is not None:
            self.draw_pursuit(scn, rec, t, robot_xy)
        if edges and rec.graphs is not None:
            self.draw_edges(scn, rec, t, robot_xy, edge_threshold)

    @staticmethod
    def _new_geom(scn):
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

    def draw_edges(self, scn, rec, t: int, robot_xy: np.ndarray, edge_threshold: float = 0.05) -> None:
        """Arrows sender -> receiver for every edge of frame `t` at or above `edge_threshold`."""
        robots = rec.robot_of_agent()
        n_robots = robot_xy.shape[0]
        for rnd in range(rec.n_rounds):
            g = rec.graphs[t, rnd]
            color = ROUND_RGBA[rnd % len(ROUND_RGBA)]
            z = _EDGE_Z + _EDGE_DZ * rnd
            offset = _EDGE_OFFSET[0] + _EDGE_OFFSET[1] * rnd
            recv, send = np.nonzero(g >= edge_threshold)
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

    def draw_trails(self, scn, rec, t: int, trail_length: int) -> None:
        """Fading discs at the last `trail_length` positions of every robot and the ball."""
        from magic_mj.scene import BALL_RGBA, TEAM_RGBA

        lo = max(0, t - trail_length)
        if lo == t:
            return
        hist = rec.qpos[lo:t]  # [k, nq], oldest first
        xy = self.robot_xy(hist)  # [k, n_robots, 2]
        fade = np.linspace(0.15, 0.6, hist.shape[0])
        colors = [TEAM_RGBA["blue"], TEAM_RGBA["red"]]
        for r in range(xy.shape[1]):
            for k in range(hist.shape[0]):
                self._add_disc(scn, xy[k, r], _TRAIL_RADIUS, 0.002, _rgba(colors[self._team[r]], fade[k]))
        if self._ball_adr >= 0:
            bxy = hist[:, self._ball_adr : self._ball_adr + 2]
            for k in range(hist.shape[0]):
                self._add_disc(scn, bxy[k], 0.6 * _TRAIL_RADIUS, 0.002, _rgba(BALL_RGBA, fade[k]))

    def draw_pursuit(self, scn, rec, t: int, robot_xy: np.ndarray) -> None:
        """Vision rings (thin lines: cheap to rasterize) around the blue robots and the prey disc."""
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
                        mujoco.mjtGeom.mjGEOM_LINE,
                        _RING_WIDTH_PX,
                        np.r_[c + ring[k], 0.003],
                        np.r_[c + ring[k + 1], 0.003],
                        _rgba(TEAM_RGBA["blue"], 0.8),
                    )
        if rec.prey_xy is not None:
            self._add_disc(scn, rec.prey_xy[t], _ROBOT_RADIUS, 0.004, PREY_RGBA, half_height=0.004)


class TextStrip:
    """The text strip of a `width` x `height` pixel band."""

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        self._font = None

    @staticmethod
    def line(rec, t: int) -> str:
        """The strip's text at frame `t`: task, time, the recording's text fields."""
        parts = [rec.task] if rec.task else []
        parts.append(f"t = {t * rec.dt:6.2f} s")
        for name, values in rec.text.items():
            parts.append(f"{name} {format_value(values[t])}")
        return "   ".join(parts)

    def draw(self, frame: np.ndarray, rec, t: int, legend: bool = True) -> None:
        """Draw the strip into the top `height` rows of `frame` [H, W, 3] uint8."""
        from PIL import Image, ImageDraw, ImageFont

        if self._font is None:
            try:
                self._font = ImageFont.load_default(size=max(8, int(self.height * 0.7)))
            except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
                self._font = ImageFont.load_default()
        h = self.height
        strip = Image.new("RGB", (self.width, h), (28, 28, 32))
        draw = ImageDraw.Draw(strip)
        pad = max(2, h // 6)
        draw.text((pad, h / 2), self.line(rec, t), fill=(240, 240, 240), font=self._font, anchor="lm")
        if legend and rec.n_rounds:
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


def format_value(value) -> str:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return _format_scalar(arr.item())
    return "-".join(_format_scalar(v) for v in arr.reshape(-1).tolist())


def _format_scalar(v) -> str:
    if isinstance(v, float):
        return str(int(v)) if v.is_integer() else f"{v:.3g}"
    return str(v)
