"""Process-level settings that must happen before JAX starts (called by the CLI and the tests)."""

from __future__ import annotations

import glob
import os


def pin_single_core_on_cpu_hosts() -> bool:
    """Pin this process to one CPU core when no NVIDIA GPU is present; returns whether it did.

    XLA:CPU in jaxlib 0.10.x can deadlock (all threads parked, 0% CPU) when a batched MJX
    executable runs repeatedly with its intra-op thread pool spread over several cores; it did so
    here at batch 64-8192 within a few calls, with and without async dispatch, multi-threaded Eigen
    or YNN fusion, and on jaxlib 0.10.1 too. On one core it never did (docs/physics.md). Must run
    before `import jax`. Set MAGIC_MJ_ALL_CORES=1 to opt out.
    """
    if os.environ.get("MAGIC_MJ_ALL_CORES") or not hasattr(os, "sched_setaffinity"):
        return False
    if glob.glob("/dev/nvidia[0-9]*") and os.environ.get("JAX_PLATFORMS", "") != "cpu":
        return False
    cores = os.sched_getaffinity(0)
    if len(cores) > 1:
        os.sched_setaffinity(0, {min(cores)})
    return True
