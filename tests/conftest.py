"""Test-wide settings: CPU only, and a persistent compilation cache so MJX compiles once."""

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")
# Tests run a few steps of many programs: compile time is most of the suite's time. XLA:CPU's
# backend optimisations cost more to compile than they save at these sizes (test_randomize.py: 247 s
# -> 195 s on one core of this CPU). Inherited by the CLI subprocesses the tests start.
os.environ.setdefault(
    "XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
)

from magic_mj.platform import pin_single_core_on_cpu_hosts  # noqa: E402

# XLA:CPU can deadlock on batched MJX over several cores; see magic_mj/platform.py. Under
# pytest-xdist (the README's `-n 2`), worker gwK takes core K of the cores the session started
# with (remembered before the controller process pins itself), so the workers never share one.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if hasattr(os, "sched_setaffinity") and not os.environ.get("MAGIC_MJ_ALL_CORES"):
    _cores = os.environ.setdefault("MAGIC_MJ_TEST_CORES", ",".join(map(str, sorted(os.sched_getaffinity(0)))))
    if _WORKER.startswith("gw"):
        _cores = [int(c) for c in _cores.split(",")]
        os.sched_setaffinity(0, {_cores[int(_WORKER[2:]) % len(_cores)]})
pin_single_core_on_cpu_hosts()

import jax  # noqa: E402

# Exported, so the CLI subprocesses the tests start share it (magic_mj.cli._setup_jax reads it)
# instead of writing to the user's ~/.cache/magic_mj/jax.
_CACHE = pathlib.Path(
    os.environ.setdefault(
        "MAGIC_MJ_JAX_CACHE", str(pathlib.Path(__file__).resolve().parents[1] / ".jax_cache")
    )
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
