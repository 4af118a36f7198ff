"""Rendering: robots in team colours, communication arrows between the right robots, video files.

CPU-only (Mesa EGL), small frames. Pixel checks project world points with `project_to_pixels`
and compare colour channels, so they test what a viewer would see, not implementation details.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import subprocess  # noqa: E402
import sys  # noqa: E402

import imageio_ffmpeg  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from magic_mj import render  # noqa: E402
from magic_mj import scene as scene_lib  # noqa: E402
from magic_mj.physics import Physics  # noqa: E402

# Blue 0-2, red 3-4. Robot 1 -> robot 0 is the edge under test; the pairs (0, 2) and (2, 3) do
# not communicate and their connecting segments stay clear of the 1 -> 0 arrow.
POSES = np.array([[-1.0, 0.5, 0.0], [0.0, -0.4, 1.0], [0.9, 0.5, 2.0], [1.1, -0.6, 3.0], [-1.1, -0.6, 0.5]])
BALL = np.array([0.4, 0.0])
SHELL_TOP = 0.07  # m, top of the robots' shell (its centre pixel shows the team colour)
W, H = 320, 240


@pytest.fixture(scope="module")
def scene():
    return scene_lib.build(scene_lib.SceneConfig(arena="soccer", n_blue=3, n_red=2))


@pytest.fixture(scope="module")
def qpos(scene):
    state = Physics(scene).make_state(jnp.asarray(POSES), jnp.asarray(BALL))
    return np.asarray(state.qpos)


@pytest.fixture(scope="module")
def top(scene):
    with render.EpisodeRenderer(scene, W, H, camera="top") as r:
        yield r


def graph_rec(qpos, weight=1.0, t=1):
    g = np.zeros((t, 2, 3, 3), np.float32)
    g[:, 0, 0, 1] = weight  # round 1: agent 1 sends to agent 0
    return render.Recording(qpos=np.repeat(qpos[None], t, 0), task="soccer", graphs=g, agent_robot=[0, 1, 2])


def window(img, u, v, r):
    """Pixels of `img` within r pixels (square) of column u, row v."""
    u, v = int(round(float(u))), int(round(float(v)))
    return img[max(0, v - r) : v + r + 1, max(0, u - r) : u + r + 1]


def point(i, z=SHELL_TOP):
    return np.array([POSES[i, 0], POSES[i, 1], z])


@pytest.mark.parametrize("camera", ["top", "perspective"])
def test_robots_show_their_team_colour(scene, qpos, top, camera):
    rec = render.Recording(qpos=qpos[None])
    if camera == "top":
        frame, r = top.render_frame(rec, 0), top
    else:
        r = render.EpisodeRenderer(scene, W, H, camera=camera)
        frame = r.render_frame(rec, 0)
    assert frame.shape == (H, W, 3) and frame.dtype == np.uint8
    for i in range(scene.n_robots):
        u, v = r.pixel(point(i))
        assert 0 <= u < W and r.strip_height <= v < H, f"robot {i} projects outside the view"
        red, green, blue = np.median(window(frame, u, v, 1).reshape(-1, 3), axis=0)
        if scene.team[i] == 0:
            assert blue > red + 60 and blue > green + 30, (camera, i, red, green, blue)
        else:
            assert red > blue + 60 and red > green + 60, (camera, i, red, green, blue)
    # The check is not trivially met: the empty floor between robots is grey.
    u, v = r.pixel(np.array([-0.5, 0.0, 0.0]))
    red, green, blue = window(frame, u, v, 0)[0, 0].astype(int)
    assert max(red, green, blue) - min(red, green, blue) < 30
    if r is not top:
        r.close()


def test_top_camera_frames_the_whole_arena(top):
    # The robot walls' outer faces: ROBOT_WALL_MARGIN outside the boundary, 2 wall radii thick.
    m = scene_lib.ROBOT_WALL_MARGIN + 2 * scene_lib.WALL_RADIUS
    x0, x1, y0, y1 = (-1.6 - m, 1.6 + m, -1.0 - m, 1.0 + m)
    corners = np.array([[x, y, 0.0] for x in (x0, x1) for y in (y0, y1)])
    u, v = top.pixel(corners)
    assert np.all((u >= 0) & (u < W) & (v >= top.strip_height) & (v < H))


def test_project_to_pixels_centre_and_orientation(scene):
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    u, v = render.project_to_pixels(model, data, "top", [0.0, 0.0, 0.0], 640, 480)
    assert (float(u), float(v)) == pytest.approx((320.0, 240.0), abs=1e-6)
    # +x is to the right and +y is up in the top view.
    (u1, u2), (v1, v2) = render.project_to_pixels(
        model, data, "top", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], 640, 480
    )
    assert u1 > 320 and v1 == pytest.approx(240) and v2 < 240 and u2 == pytest.approx(320)


def test_edge_drawn_between_communicating_robots_only(qpos, top):
    plain = top.render_frame(render.Recording(qpos=qpos[None], task="soccer"), 0).astype(int)
    with_edge = top.render_frame(graph_rec(qpos), 0).astype(int)
    changed = np.abs(with_edge - plain).max(axis=-1) > 40
    changed[: top.strip_height] = False  # the legend in the strip changes too

    def segment_hits(i, j):
        hits = []
        for f in np.linspace(0.3, 0.7, 9):
            xyz = (1 - f) * point(i, 0.085) + f * point(j, 0.085)
            u, v = top.pixel(xyz)
            hits.append(window(changed, u, v, 5).any())
        return np.array(hits)

    assert segment_hits(1, 0).all(), "the 1 -> 0 arrow is missing somewhere along its segment"
    assert not segment_hits(0, 2).any() and not segment_hits(2, 3).any(), "an edge where no message flows"
    # Drawn in round 1's colour (yellow): strong red and green, little blue.
    u, v = top.pixel(0.5 * point(1, 0.085) + 0.5 * point(0, 0.085))
    win, mask = window(with_edge, u, v, 5), window(changed, u, v, 5)
    red, green, blue = np.median(win[mask], axis=0)
    assert red > 180 and green > 140 and blue < red - 80, (red, green, blue)

    # Direction: the arrowhead sits at the receiver (robot 0), so more pixels change near it than
    # at the same distance from the sender.
    def changed_near(end, other):
        d = point(other) - point(end)
        u, v = top.pixel(point(end, 0.085) + d / np.linalg.norm(d) * 0.09)
        return int(window(changed, u, v, 5).sum())

    assert changed_near(0, 1) > 1.3 * changed_near(1, 0)


def test_edge_weight_sets_its_strength(qpos, top):
    plain = top.render_frame(render.Recording(qpos=qpos[None]), 0).astype(int)
    mid = 0.5 * point(1, 0.085) + 0.5 * point(0, 0.085)
    u, v = top.pixel(mid)

    def strength(weight):
        frame = top.render_frame(graph_rec(qpos, weight), 0).astype(int)
        return int(window(np.abs(frame - plain), u, v, 5).sum())

    weak, strong = strength(0.25), strength(1.0)
    assert 0 < weak < 0.8 * strong
    assert strength(0.01) == 0  # below edge_threshold: not drawn


def test_pursuit_overlays_and_trails(scene, qpos, top):
    prey = np.array([0.5, 0.6])
    rec = render.Recording(qpos=np.repeat(qpos[None], 3, 0), task="pursuit", vision_radius=0.3, prey_xy=prey)
    top.trails = True
    try:
        frame = top.render_frame(rec, 2).astype(int)
    finally:
        top.trails = False
    plain = top.render_frame(render.Recording(qpos=qpos[None]), 0).astype(int)
    red, green, blue = np.median(window(frame, *top.pixel(np.r_[prey, 0.008]), 1).reshape(-1, 3), axis=0)
    assert green > red + 60 and green > blue + 60, "the prey is not a green disc"
    # The vision ring passes 0.3 m from each blue robot, not around the red ones.
    ring = lambda i: window(np.abs(frame - plain).max(-1), *top.pixel(point(i, 0.003) + [0.3, 0, 0]), 1).max()  # noqa: E731
    assert all(ring(i) > 30 for i in range(3))
    assert ring(3) < 10 and ring(4) < 10


def test_text_strip_sits_above_the_view(qpos, top):
    rec = render.Recording(qpos=np.repeat(qpos[None], 2, 0), task="soccer", text={"score": [[0, 0], [1, 0]]})
    f0, f1 = top.render_frame(rec, 0), top.render_frame(rec, 1)
    s = top.strip_height
    assert s > 0 and not np.array_equal(f0[:s], f1[:s])  # time and score change in the strip
    assert np.array_equal(f0[s:], f1[s:])  # the 3-D view is untouched by the text


def test_unknown_camera_lists_valid_ones(scene):
    with pytest.raises(ValueError, match="top.*perspective"):
        render.EpisodeRenderer(scene, W, H, camera="side")


def test_missing_gl_gives_a_clear_error(scene, monkeypatch):
    def broken(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded into this process")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    with pytest.raises(RuntimeError, match="MUJOCO_GL=egl"):
        render.EpisodeRenderer(scene, W, H)


def test_unwritable_paths_fail_before_rendering(scene, qpos, tmp_path, monkeypatch):
    afile = tmp_path / "file.txt"
    afile.write_text("x")
    for bad in (tmp_path / "missing" / "v.mp4", afile / "v.mp4", tmp_path):
        with pytest.raises(render.OutputPathError, match=str(bad).replace("\\", "\\\\")):
            render.check_writable(bad if bad != tmp_path else tmp_path, fmt="mp4")
    with pytest.raises(ValueError, match="format"):
        render.check_writable(tmp_path / "v.avi")

    def no_render(*args, **kwargs):
        raise AssertionError("rendering started before the output path was checked")

    monkeypatch.setattr(render.EpisodeRenderer, "__init__", no_render)
    with pytest.raises(OSError, match="missing"):
        render.render_episodes(scene, render.Recording(qpos=qpos[None]), tmp_path / "missing" / "v.mp4")


def test_mp4_decodes_with_frame_count_size_and_fps(scene, qpos, tmp_path):
    n = 5
    rec = render.Recording(qpos=np.repeat(qpos[None], n, 0), task="soccer", text={"steps": np.arange(n)})
    path = render.render_episodes(scene, rec, tmp_path / "ep.mp4", width=160, height=120, progress=False)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    frames = list(reader)
    assert len(frames) == n
    assert tuple(meta["size"]) == (160, 120)
    assert meta["fps"] == pytest.approx(render.DEFAULT_FPS, abs=0.01)
    assert abs(render.DEFAULT_FPS - 1 / 0.033) < 1e-3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.mp4"]  # no temporary files left


def test_odd_sizes_gif_and_atomic_replace(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (4, 31, 45, 3), dtype=np.uint8)
    mp4 = render.write_video(tmp_path / "odd.mp4", frames, fps=10)
    assert tuple(imageio_ffmpeg.read_frames(str(mp4)).__next__()["size"]) == (46, 32)  # padded even
    gif = render.write_video(tmp_path / "anim.gif", (f for f in frames), fps=render.DEFAULT_FPS)
    with Image.open(gif) as im:
        assert im.n_frames == 4 and im.size == (45, 31)
        total = 0
        for k in range(im.n_frames):
            im.seek(k)
            total += im.info["duration"]
    assert total == pytest.approx(1000 * 4 / render.DEFAULT_FPS, abs=10)  # real time within a GIF tick
    before = mp4.read_bytes()
    with pytest.raises(ValueError):
        render.write_video(mp4, [], fps=10)  # a failed write keeps the old file and leaves no temp
    assert mp4.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anim.gif", "odd.mp4"]


def test_tile_grid_and_padding():
    eps = [np.full((t, 4, 6, 3), 50 * (k + 1), np.uint8) for k, t in enumerate((2, 3, 4))]
    eps[0][-1] = 7  # the last frame, to be held
    out = render.tile(eps)
    assert (
        render.grid_shape(3) == (2, 2) and render.grid_shape(5) == (2, 3) and render.grid_shape(1) == (1, 1)
    )
    assert out.shape == (4, 8, 12, 3)
    assert (out[2:, :4, :6] == 7).all()  # the 2-frame episode holds its last frame
    assert (out[:, 4:, 6:] == 0).all()  # the empty cell is black
    assert (out[:, 4:, :6] == 150).all()
    with pytest.raises(ValueError):
        render.tile([eps[0], np.zeros((2, 5, 6, 3), np.uint8)])


def test_recording_validates_shapes(qpos):
    with pytest.raises(ValueError, match="graphs"):
        render.Recording(qpos=np.repeat(qpos[None], 3, 0), graphs=np.zeros((2, 1, 3, 3)))
    with pytest.raises(ValueError, match="score"):
        render.Recording(qpos=np.repeat(qpos[None], 3, 0), text={"score": [1, 2]})
    rec = render.Recording(qpos=np.repeat(qpos[None], 3, 0), graphs=np.zeros((3, 3, 3)), prey_xy=[0.1, 0.2])
    assert rec.n_rounds == 1 and rec.prey_xy.shape == (3, 2) and len(rec) == 3


def test_import_is_side_effect_free_and_headless_helper():
    code = (
        "import os, sys\n"
        "import magic_mj.render as r\n"
        "assert 'mujoco' not in sys.modules, 'importing render imported mujoco'\n"
        "assert 'MUJOCO_GL' not in os.environ\n"
        "assert r.ensure_headless_gl() == 'egl' and os.environ['MUJOCO_GL'] == 'egl'\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=120)


def test_full_quality_keeps_the_models_visual_settings_and_looks_the_same(scene, qpos, top):
    assert top.quality == "fast" and top.model.vis.quality.offsamples == 0
    rec = render.Recording(qpos=qpos[None])
    with render.EpisodeRenderer(scene, W, H, camera="top", quality="full") as full:
        assert full.model.vis.quality.offsamples == scene.model.vis.quality.offsamples > 0
        a, b = top.render_frame(rec, 0).astype(int), full.render_frame(rec, 0).astype(int)
    # Anti-aliasing and tessellation change edges only: a robot's centre keeps its colour.
    for i in range(scene.n_robots):
        u, v = top.pixel(point(i))
        med = [np.median(window(x, u, v, 1).reshape(-1, 3), axis=0) for x in (a, b)]
        assert np.abs(med[0] - med[1]).max() < 25
    with pytest.raises(ValueError, match="quality"):
        render.EpisodeRenderer(scene, W, H, quality="ultra")


def test_tiled_episodes_stream_with_a_stride_and_hold_the_shorter_ones_last_frame(scene, qpos, tmp_path):
    moved = qpos.copy()
    moved[scene.robot_qpos_adr[0]] += 0.5  # robot 0 jumps at frame 3 of the long episode
    long = render.Recording(qpos=np.stack([qpos] * 3 + [moved] * 4), task="long")
    short = render.Recording(qpos=np.repeat(qpos[None], 3, 0), task="short")
    path = render.render_episodes(scene, [long, short], tmp_path / "t.mp4", width=96, height=64, stride=2,
                                  progress=False, text=False, gap=0)  # fmt: skip
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(64, 192, 3).astype(int) for f in reader]
    assert len(frames) == 4 and tuple(meta["size"]) == (192, 64)  # ceil(7 / 2) frames, 2 tiles wide
    assert meta["fps"] == pytest.approx(render.DEFAULT_FPS / 2, abs=0.01)  # still real time
    right = [f[:, 96:] for f in frames]
    assert np.abs(right[3] - right[1]).max() < 40  # the short episode holds its last frame
    assert np.abs(frames[3][:, :96] - frames[0][:, :96]).max() > 60  # while the long one moves on
