"""Process-level settings that must happen before JAX starts (called by the CLI and the tests)."""

from __future__ import annotations

import glob
import os


def _pinned_counts(cores: set[int]) -> dict[int, int]:
    """How many other processes are pinned to each single core of `cores` (/proc/*/status)."""
    counts = dict.fromkeys(cores, 0)
    me = os.getpid()
    for status in glob.glob("/proc/[0-9]*/status"):
        try:
            if int(status.split("/")[2]) == me:
                continue
            with open(status) as f:
                allowed = next((ln.split()[1] for ln in f if ln.startswith("Cpus_allowed_list:")), "")
        except (OSError, ValueError, IndexError):
            continue
        if allowed.isdigit() and int(allowed) in counts:
            counts[int(allowed)] += 1
    return counts


def _least_loaded_core(cores: set[int]) -> int:
    """The core of `cores` with the fewest processes already pinned to it alone (ties: by pid), so
    several magic_mj processes started on one host spread over its cores instead of all landing
    on the lowest one."""
    counts = _pinned_counts(cores)
    order = sorted(cores)
    return min(order, key=lambda c: (counts[c], (order.index(c) - os.getpid()) % len(order)))


def pin_single_core_on_cpu_hosts() -> bool:
    """Pin this process to one CPU core when no NVIDIA GPU is present; returns whether it did.

    XLA:CPU in jaxlib 0.10.x can deadlock (all threads parked, 0% CPU) when a batched MJX
    executable runs repeatedly with its intra-op thread pool spread over several cores; it did so
    here at batch 64-8192 within a few calls, with and without async dispatch, multi-threaded Eigen
    or YNN fusion, and on jaxlib 0.10.1 too. On one core it never did (docs/physics.md). Must run
    before `import jax`. The core is the one of the inherited affinity set with the fewest processes pinned to it (`taskset -c N`
    chooses it outright). Set MAGIC_MJ_ALL_CORES=1 to opt out.
    """
    if os.environ.get("MAGIC_MJ_ALL_CORES") or not hasattr(os, "sched_setaffinity"):
        return False
    if glob.glob("/dev/nvidia[0-9]*") and os.environ.get("JAX_PLATFORMS", "") != "cpu":
        return False
    cores = os.sched_getaffinity(0)
    if len(cores) > 1:
        os.sched_setaffinity(0, {_least_loaded_core(cores)})
    return True
