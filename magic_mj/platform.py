"""Process-level settings that must happen before JAX starts (called by the CLI and the tests)."""

from __future__ import annotations

import glob
import os
import time


def _idlest_core(cores: set[int], sample_s: float = 0.05) -> int:
    """The core of `cores` with the most idle time over `sample_s` seconds (/proc/stat); the lowest
    core where /proc/stat cannot be read. Several magic_mj processes started on one host then
    spread over its cores instead of all landing on the lowest one."""

    def idle() -> dict[int, int]:
        out = {}
        with open("/proc/stat") as f:
            for line in f:
                name, *vals = line.split()
                if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cores:
                    out[int(name[3:])] = int(vals[3]) + int(vals[4])  # idle + iowait jiffies
        return out

    try:
        before = idle()
        time.sleep(sample_s)
        after = idle()
        return max(sorted(cores), key=lambda c: after.get(c, 0) - before.get(c, 0))
    except (OSError, ValueError, IndexError):
        return min(cores)


def pin_single_core_on_cpu_hosts() -> bool:
    """Pin this process to one CPU core when no NVIDIA GPU is present; returns whether it did.

    XLA:CPU in jaxlib 0.10.x can deadlock (all threads parked, 0% CPU) when a batched MJX
    executable runs repeatedly with its intra-op thread pool spread over several cores; it did so
    here at batch 64-8192 within a few calls, with and without async dispatch, multi-threaded Eigen
    or YNN fusion, and on jaxlib 0.10.1 too. On one core it never did (docs/physics.md). Must run
    before `import jax`. The core is the idlest of the inherited affinity set (`taskset -c N`
    chooses it outright). Set MAGIC_MJ_ALL_CORES=1 to opt out.
    """
    if os.environ.get("MAGIC_MJ_ALL_CORES") or not hasattr(os, "sched_setaffinity"):
        return False
    if glob.glob("/dev/nvidia[0-9]*") and os.environ.get("JAX_PLATFORMS", "") != "cpu":
        return False
    cores = os.sched_getaffinity(0)
    if len(cores) > 1:
        os.sched_setaffinity(0, {_idlest_core(cores)})
    return True
