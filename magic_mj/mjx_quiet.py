"""`mujoco.mjx`, imported without the lines its optional Warp backend prints.

mujoco-mjx 3.17.0 tries to import NVIDIA Warp when `mujoco.mjx` is first imported and, when Warp is
not installed, `print`s "Failed to import warp: ..." and "Failed to import mujoco_warp: ..." to
stdout (mujoco/mjx/warp/__init__.py, a bare print: no logging level or environment variable turns
it off). magic_mj does not use the Warp backend, and those lines break machine-readable output
(`magic-mj eval --json > r.json`), so the first import runs with stdout captured; what it printed
is kept in `WARP_IMPORT_MESSAGE`. Import `mjx` from here (`from magic_mj.mjx_quiet import mjx`).
"""

from __future__ import annotations

import contextlib
import io

_captured = io.StringIO()
with contextlib.redirect_stdout(_captured):
    from mujoco import mjx

WARP_IMPORT_MESSAGE = _captured.getvalue()
"""What mujoco.mjx printed on import (empty when it was imported before, or Warp is installed)."""

__all__ = ["WARP_IMPORT_MESSAGE", "mjx"]
