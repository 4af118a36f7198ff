"""Files that must not be lost or half-written: atomic writes, write probes, JSON, metrics CSV.

- `atomic_write_bytes` / `atomic_write_text`: through a temporary file in the same directory,
  fsync, then `os.replace`; readers see the old file or the new one, never a torn one.
- `ensure_writable_dir` (a directory) and `check_writable_file` (a file about to be written):
  fail before any work, naming the path; both probe with a real temporary file (permission bits
  alone mislead, e.g. for root), and leave nothing behind.
- `json_ready` / `dumps`: configs and results as strict JSON (non-finite numbers as null).
- `read_metrics_csv`, `truncate_metrics_csv`, `fsync_path`: the training log `metrics.csv`; a
  damaged row names the file and line, a resume keeps exactly the rows up to its checkpoint;
  `read_metrics_csv` also reads a log committed gzipped (`metrics.csv.gz`).
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import io
import json
import math
import os
import pathlib
import tempfile
from collections.abc import Mapping
from typing import Any


class OutputDirError(RuntimeError):
    """The output directory can't be created or written."""


class OutputPathError(OSError):
    """An output file cannot be written (missing directory, a directory, no permission)."""


def ensure_writable_dir(path: str | os.PathLike) -> pathlib.Path:
    """Create `path` (and parents) if needed and check a file can be written there.

    Raises OutputDirError naming the directory and the OS error; leaves nothing behind.
    """
    path = pathlib.Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=path)
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise OutputDirError(f"output directory {str(path)!r} is not writable: {e}") from e
    return path


def check_writable_file(
    path: str | os.PathLike, what: str = "output", make_parents: bool = False
) -> pathlib.Path:
    """Fail fast, before any work, if `path` cannot be written; return it as a Path.

    Raises OutputPathError naming the path when its directory is missing (unless `make_parents`),
    is not a directory or refuses a new file, when the path is a directory, or when an existing
    file there is read-only.
    """
    p = pathlib.Path(path).expanduser()
    if p.is_dir():
        raise OutputPathError(f"cannot write {what} to {str(p)!r}: it is a directory")
    parent = p.parent
    if make_parents and not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputPathError(
                f"cannot write {what} to {str(p)!r}: cannot create {str(parent)!r}: {err}"
            ) from None
    if not parent.is_dir():
        state = "does not exist" if not parent.exists() else "is not a directory"
        raise OutputPathError(f"cannot write {what} to {str(p)!r}: the directory {str(parent)!r} {state}")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{p.name}.", suffix=".probe")
    except OSError as err:
        raise OutputPathError(f"cannot write {what} to {str(p)!r}: {err.strerror or err}") from None
    os.close(fd)
    os.unlink(probe)
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"cannot write {what} to {str(p)!r}: the existing file is not writable")
    return p


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write a text file through a temporary file in the same directory and an atomic rename."""
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write a file through a temporary file in the same directory and an atomic rename."""
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


def save_figure(fig: Any, path: str | os.PathLike, dpi: int = 80) -> None:
    """A matplotlib figure as PNG at `path`, written atomically (a reader never sees half a plot)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    atomic_write_bytes(path, buf.getvalue())


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = ".tmp"):
    """A temporary path beside `path` to write (by any means: a file object, ffmpeg, ...); on
    success it is fsynced and renamed onto `path` (mode 0644), on any error removed.

        with atomic_output("video.mp4", suffix=".tmp.mp4") as tmp:
            write_somehow(tmp)
    """
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        fsync_path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be read by others
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def fsync_path(path: str | os.PathLike) -> None:
    """Flush a file's written data to disk (no-op when the file does not exist)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def json_ready(obj: Any) -> Any:
    """obj with tuples as lists, numpy scalars as Python numbers and non-finite floats (NaN, +-inf)
    as None, as strict JSON round-trips it (JSON has no NaN or Infinity; `null` stands for a value
    that has none, e.g. the success of a batch where no episode ended)."""
    import numpy as np

    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj: Any, indent: int | None = 2, sort_keys: bool = True) -> str:
    """Strict JSON (RFC 8259: no NaN / Infinity, written as null; `json_ready`)."""
    return json.dumps(json_ready(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)


class MetricsFileError(ValueError):
    """metrics.csv has a damaged row; the message names the file and the line."""


def read_metrics_csv(
    path: str | os.PathLike, drop_torn_tail: bool = False
) -> tuple[list[str], list[dict[str, float]]]:
    """(columns, rows as floats) of a training log, or of one committed gzipped (a path ending in
    .gz). A row that does not parse raises MetricsFileError naming the file and line, unless it is
    the last row and `drop_torn_tail` (what a crash in the middle of an append leaves)."""
    path = pathlib.Path(path)
    if not path.is_file():
        return [], []
    lines = (
        gzip.decompress(path.read_bytes()).decode() if path.suffix == ".gz" else path.read_text()
    ).splitlines()
    if not lines:
        return [], []
    columns = next(csv.reader([lines[0]]))
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        values = next(csv.reader([line]), [])
        try:
            if len(values) != len(columns):
                raise ValueError(f"{len(values)} fields, the header has {len(columns)}")
            rows.append({c: float(v) for c, v in zip(columns, values, strict=True)})
        except ValueError as e:
            if drop_torn_tail and i == len(lines):
                break
            raise MetricsFileError(f"{path}: line {i} is damaged ({e}); remove or repair that row") from None
    return columns, rows


def truncate_metrics_csv(path: str | os.PathLike, last_update: int) -> int:
    """Keep the rows of `metrics.csv` up to update `last_update` (those a resume from that
    checkpoint does not recompute), rewritten atomically; returns how many rows were dropped."""
    path = pathlib.Path(path)
    columns, rows = read_metrics_csv(path, drop_torn_tail=True)
    if not columns:
        return 0
    kept = [r for r in rows if r.get("update", 0.0) <= last_update]
    dropped = len(path.read_text().splitlines()) - 1 - len(kept)
    if dropped == 0:
        return 0
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({c: repr(r[c]) for c in columns} for r in kept)
    atomic_write_text(path, buf.getvalue())
    return dropped
