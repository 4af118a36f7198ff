"""Writing frames as video files, and tiling episodes side by side.

`write_video` writes uint8 RGB frames as an MP4 (h264 through mediapy with imageio-ffmpeg's own
ffmpeg binary, no system ffmpeg needed) or a GIF (Pillow), atomically (a temporary file in the
same directory, then `os.replace`). `check_writable` fails before any rendering if the path cannot
be written. `tile` puts K episodes into one near-square grid of frames.

Frame rate: a Recording carries one frame per control step (`robot.CONTROL_DT` = 0.033 s), so the
default video rate is 1 / 0.033 = 30.303 fps (`DEFAULT_FPS`; ffmpeg stores it as the rational
30303/1000) and video time is real time. GIF delays come in 10 ms units; `write_video` alternates
30 and 40 ms delays so that a GIF also plays in real time on average.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from magic_mj import robot
from magic_mj.fileio import OutputPathError, atomic_output, check_writable_file

DEFAULT_FPS = round(1.0 / robot.CONTROL_DT, 3)
"""Video frames per second for one frame per control step: 30.303 (real time)."""

VIDEO_FORMATS = ("mp4", "gif")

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


def tile_frame(tiles: Sequence[np.ndarray], gap: int = 0) -> np.ndarray:
    """One frame of `tile`: K frames [H, W, 3] of one size -> [rows * H + (rows - 1) gap,
    cols * W + (cols - 1) gap, 3], empty cells and separators black."""
    return tile([t[None] for t in tiles], gap)[0]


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
    video_format(path, fmt)
    return check_writable_file(path, "video", make_parents=make_parents)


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
    with atomic_output(p, suffix=f".tmp.{kind}") as tmp:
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


__all__ = [
    "DEFAULT_FPS",
    "VIDEO_FORMATS",
    "OutputPathError",
    "check_writable",
    "grid_shape",
    "tile",
    "tile_frame",
    "video_format",
    "write_video",
]
