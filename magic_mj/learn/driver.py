"""The host-side training driver: run directory, checkpoints and bit-identical resume, chunks
of compiled updates, callbacks, the JSON summary. The pure update is `magic_mj.learn.train`.

    summary = run_training(config, env, policy, "runs/x", resume=True)
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

from magic_mj.learn import checkpoint as ckpt_lib
from magic_mj.learn import distributed
from magic_mj.learn.logger import RunLogger
from magic_mj.learn.rollout import LinkMaskFn
from magic_mj.learn.stopping import GracefulStop
from magic_mj.learn.train import (
    RESUMABLE_FIELDS,
    TrainConfig,
    TrainState,
    config_to_dict,
    make_optimizer,
    make_train,
)
from magic_mj.policies.base import Policy
from magic_mj.tasks.base import Env


def _jsonable_fields(obj: Any) -> dict[str, Any]:
    """Public JSON-able attributes of an env or policy (dataclass fields or instance vars)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        items = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    else:
        items = {k: v for k, v in vars(obj).items() if not k.startswith("_")}
    out = {}
    for k, v in items.items():
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = dataclasses.asdict(v)
        try:
            ckpt_lib.dumps(v)
        except TypeError:
            continue  # models, arrays, callables: not part of the description
        out[k] = ckpt_lib.json_ready(v)
    return out


def describe(obj: Any) -> dict[str, Any]:
    """{"name", "class" (module.qualname), "fields"} of an env or policy, stored in checkpoints so
    evaluation can rebuild it and resume can check it is the same."""
    cls = type(obj)
    return {"name": getattr(obj, "name", cls.__name__), "class": f"{cls.__module__}.{cls.__qualname__}",
            "fields": _jsonable_fields(obj)}  # fmt: skip


def run_meta(config: TrainConfig, env: Env, policy: Policy) -> dict[str, Any]:
    return {"config": config_to_dict(config), "env": describe(env), "policy": describe(policy)}


_BOOKKEEPING = ("update", "env_steps", "time_s")

Callback = Callable[[int, dict[str, float]], Any]
"""(update number, logged row) -> anything; returning True stops the run after a checkpoint."""


def _row(update: int, env_steps: float, metrics: dict[str, np.ndarray], i: int, dt_per_update: float,
         elapsed: float) -> dict[str, float]:  # fmt: skip
    """The logged row of update `update` (the i-th of a chunk); env_steps counts the real steps so far."""
    row = {"update": float(update), "env_steps": float(env_steps), "time_s": elapsed}
    row["env_sps"] = float(metrics["batch_env_steps"][i]) / dt_per_update
    row["agent_sps"] = float(metrics["agent_steps"][i]) / dt_per_update
    for k, v in metrics.items():
        if k == "density":
            for r in range(v.shape[-1]):
                row[f"density_r{r}"] = float(v[i, r])
        elif k not in ("agent_steps", "batch_env_steps"):
            row[k] = float(v[i])
    return row


def _nanmean(values: Sequence[float]) -> float | None:
    """Mean of the finite values; None (JSON null) when there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else None


def _fmt(v: float) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.3g}"


class NonFiniteError(RuntimeError):
    """Training produced a non-finite loss, gradient or parameter; the run stops before saving it
    (its newest checkpoint is the last finite state). The message is one line and names the update."""


_FINITE_METRICS = ("loss", "action_loss", "value_loss", "grad_norm")
"""What every learner logs and a non-finite update spoils (success & co. are NaN, legitimately,
in a batch where no episode ended)."""


def _first_non_finite(metrics: dict[str, np.ndarray], n: int) -> tuple[int, str] | None:
    """(index in the chunk, metric) of the first update whose loss or gradient norm is not
    finite, or None: one reduction over the chunk's metrics, already on the host."""
    names = [k for k in _FINITE_METRICS if k in metrics]
    if not names:
        return None
    bad = ~np.isfinite(np.stack([np.asarray(metrics[k], np.float64).reshape(n) for k in names]))
    if not bad.any():
        return None
    i = int(np.argmax(bad.any(0)))
    return i, names[int(np.argmax(bad[:, i]))]


@jax.jit
def _all_finite(tree) -> jax.Array:
    leaves = [
        jax.numpy.isfinite(x).all()
        for x in jax.tree.leaves(tree)
        if jax.numpy.issubdtype(x.dtype, jax.numpy.inexact)
    ]
    return jax.numpy.all(jax.numpy.stack(leaves)) if leaves else jax.numpy.asarray(True)


def window_success(rows: Sequence[dict[str, float]], key: str = "success") -> dict[str, float | None]:
    """The training success to report: `last`, the newest logged window's (the last row where
    episodes ended, i.e. where `key` is finite), and `best`, the highest so far, with the update
    of each; None where no window had one. (Not the mean over rows: early windows would drag it.)"""
    finite = [r for r in rows if key in r and math.isfinite(r[key])]
    if not finite:
        return {"last": None, "last_update": None, "best": None, "best_update": None}
    best = max(finite, key=lambda r: r[key])
    return {"last": finite[-1][key], "last_update": int(finite[-1]["update"]), "best": best[key],
            "best_update": int(best["update"])}  # fmt: skip


def run_training(
    config: TrainConfig,
    env: Env,
    policy: Policy,
    out_dir: str | os.PathLike,
    *,
    resume: bool = False,
    progress: bool = True,
    callbacks: Sequence[Callback] = (),
    link_mask_fn: LinkMaskFn | None = None,
    init_params: Any = None,
) -> dict[str, Any]:
    """Train with logging and checkpoints in `out_dir`; returns the JSON summary (also written).

    Writes out_dir/{metrics.csv, tb/, summary.json, learning_curves.png, config.json,
    checkpoints/<update>/}. resume=True continues from the latest checkpoint (bit-identical to an
    uninterrupted run with the same config); it starts fresh if there is none. Without resume an
    out_dir that already holds checkpoints is refused rather than overwritten. init_params
    (fine-tuning): a run that starts fresh takes these policy parameters (same tree as
    `policy.init`) instead of the seed's, with a fresh optimiser state; a resumed run ignores them.

    Raises OutputDirError (not writable / holds another run), ConfigMismatchError (resuming a
    checkpoint of another config, env or policy), CorruptCheckpointError.
    """
    out = ckpt_lib.ensure_writable_dir(out_dir)
    fns = make_train(config, env, policy, link_mask_fn=link_mask_fn)
    meta = run_meta(config, env, policy)
    ckpt = ckpt_lib.Checkpointer(out / "checkpoints", max_to_keep=config.keep_checkpoints)
    try:
        key = jax.random.key(config.seed)
        found = ckpt_lib.resume_point(
            ckpt, meta, fns.init, key, resume=resume, out=out, ignore=RESUMABLE_FIELDS
        )
        if found is not None:
            state, latest, saved = found
            start = (latest, int(saved.get("env_steps", latest * config.steps_per_update)))
        else:
            state = jax.jit(fns.init)(key)
            if init_params is not None:
                params = jax.tree.map(jax.numpy.asarray, init_params)
                state = state.replace(params=params, opt_state=make_optimizer(config).init(params))
            start = (0, 0)
        state = place_on_devices(config, state)
        if distributed.is_writer():
            ckpt_lib.atomic_write_text(out / "config.json", ckpt_lib.dumps(meta))
        return _loop(config, fns, state, start, out, ckpt, meta, progress, callbacks)
    finally:
        ckpt.close()


def place_on_devices(config: TrainConfig, state: TrainState) -> TrainState:
    """Shard the env batch over `config.num_devices` devices (no-op on one device)."""
    n = config.num_devices or jax.device_count()
    if n <= 1:
        return state
    if n > jax.device_count():
        raise ValueError(f"num_devices={n} but only {jax.device_count()} devices are visible")
    mesh = distributed.make_mesh(jax.devices()[:n])
    return distributed.shard_train_state(state, mesh, (config.num_envs, config.pool_size))


def _loop(config, fns, state, start_at, out, ckpt, meta, progress, callbacks):
    """Chunks of compiled updates until done or a callback stops it; checkpoints every
    `checkpoint_every` updates, at the end and on a stop. start_at = (update, env steps) resumed."""
    from tqdm.auto import tqdm

    start, start_steps = start_at
    # On several hosts every process runs the loop (the update is one SPMD program) and saves its
    # part of the checkpoint; only the writer (process 0) writes the logs and the summary.
    writer = distributed.is_writer()
    logger = RunLogger(out, start, config.steps_per_update, start_env_steps=start_steps, write=writer)
    total = config.num_updates
    chunk_fns: dict[int, Any] = {}
    compile_s = 0.0

    def chunk(n):
        nonlocal compile_s
        if n not in chunk_fns:
            t0 = time.perf_counter()
            scan = jax.jit(lambda s: jax.lax.scan(lambda c, _: fns.update(c), s, None, length=n))
            chunk_fns[n] = scan.lower(state).compile()
            compile_s += time.perf_counter() - t0
        return chunk_fns[n]

    def save(u, st):
        if not bool(_all_finite(st.params)):  # once per checkpoint: the save syncs anyway
            last = ckpt.latest_step()
            kept = (
                f"the newest checkpoint, update {last}, is the last finite state"
                if last
                else "no checkpoint saved"
            )
            raise NonFiniteError(f"training diverged: the parameters after update {u} are not finite; not saved "
                                 f"({kept})")  # fmt: skip
        ckpt.save(u, st, st.params, {**meta, "update": u, "env_steps": steps})

    bar = tqdm(total=total, initial=start, unit="upd", disable=not progress, dynamic_ncols=True)
    u, steps, train_s, stop = start, start_steps, 0.0, False
    # Wall time continues from the run we resume.
    t_start = time.perf_counter() - (logger.rows[-1]["time_s"] if logger.rows else 0.0)
    graceful = GracefulStop().__enter__()  # SIGTERM / Ctrl-C: finish the chunk, checkpoint, stop
    try:
        while u < total and not stop:
            next_ckpt = (u // config.checkpoint_every + 1) * config.checkpoint_every
            n = min(config.updates_per_chunk, next_ckpt - u, total - u)
            fn = chunk(n)
            t0 = time.perf_counter()
            state, metrics = fn(state)
            metrics = jax.device_get(metrics)
            dt = time.perf_counter() - t0
            train_s += dt
            diverged = _first_non_finite(metrics, n)
            for i in range(n if diverged is None else diverged[0]):
                steps += int(metrics["batch_env_steps"][i])
                row = _row(u + i + 1, steps, metrics, i, dt / n, time.perf_counter() - t_start)
                if (u + i + 1) % config.log_every == 0 or u + i + 1 == total:
                    logger.log(row)
                for cb in callbacks:
                    stop = (cb(u + i + 1, row) is True) or stop
            if diverged is not None:
                i, name = diverged
                last = ckpt.latest_step()
                kept = (
                    f"the newest checkpoint, update {last}, is the last finite state"
                    if last
                    else "no checkpoint saved"
                )
                raise NonFiniteError(f"training diverged: {name} is not finite at update {u + i + 1}; stopped without "
                                     f"saving it ({kept})")  # fmt: skip
            stop = stop or graceful.requested is not None
            u += n
            bar.update(n)
            won = window_success(logger.rows)
            bar.set_postfix_str(
                f"success {_fmt(won['last']) if won['last'] is not None else '-'} "
                f"(best {_fmt(won['best']) if won['best'] is not None else '-'}) "
                f"steps {_fmt(row.get('steps_taken', math.nan))} return {_fmt(row.get('return', math.nan))} "
                f"{row['env_sps']:.0f} env-steps/s"
            )
            if u % config.checkpoint_every == 0 or u == total or stop:
                save(u, state)
                logger.flush()
                logger.plot()
    finally:
        graceful.__exit__()
        bar.close()
        logger.close()

    summary = _summary(meta, logger, u, steps, start, start_steps, stop, compile_s, train_s)
    summary["stopped_by"] = graceful.requested
    if writer:
        ckpt_lib.atomic_write_text(out / "summary.json", ckpt_lib.dumps(summary))
    return summary


def _summary(meta, logger, updates, steps, start, start_steps, stop, compile_s, train_s) -> dict[str, Any]:
    """summary.json: the run's description, counts and timings; `final`, the mean of the last
    10 logged rows of every metric; `last`, the last logged row; `success`, the last window's
    success and the best so far (`window_success`: what `train` reports)."""
    last = logger.rows[-10:]
    return {
        **meta,
        "updates": updates,
        "env_steps": steps,
        "resumed_from": start or None,
        "stopped_early": stop,
        "compile_s": compile_s,
        "train_s": train_s,
        "env_sps": (steps - start_steps) / train_s if train_s > 0 else math.nan,
        "final": {k: _nanmean([r[k] for r in last]) for k in (logger.columns or ()) if k not in _BOOKKEEPING},
        "last": (
            {k: (v if math.isfinite(v) else None) for k, v in logger.rows[-1].items()} if logger.rows else {}
        ),
        "success": window_success(logger.rows),
        "files": {
            "csv": "metrics.csv",
            "tensorboard": "tb",
            "curves": "learning_curves.png",
            "checkpoints": "checkpoints",
        },
    }
