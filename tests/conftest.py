"""Test-wide settings: CPU only, and a persistent compilation cache so MJX compiles once."""

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")

from magic_mj.platform import pin_single_core_on_cpu_hosts  # noqa: E402

# XLA:CPU can deadlock on batched MJX over several cores; see magic_mj/platform.py.
pin_single_core_on_cpu_hosts()

import jax  # noqa: E402

_CACHE = pathlib.Path(os.environ.get("MAGIC_MJ_JAX_CACHE", pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
