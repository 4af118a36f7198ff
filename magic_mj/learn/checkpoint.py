"""Training checkpoints with orbax: atomic, self-describing, resumable bit for bit.

Layout: `<run>/checkpoints/<update>/` holds three orbax items:
  state   the whole train state (params, optimiser state, rollout state with env states and
          carries, RNG key, update counter) stored as its flat list of leaves; restoring needs the
          structure, which `make_train(...).init` rebuilds from the config;
  params  the policy parameters in their own nested structure, readable without any template
          (`load_params`), for evaluation and rendering;
  meta    JSON: format version, the full TrainConfig, env and policy descriptions, update and
          env-step counters.
Orbax writes every checkpoint into a temporary directory and renames it when complete, so a run
killed mid-save leaves no partial checkpoint that looks finished (stale temporaries are removed
when the manager opens the directory).

Typed PRNG keys (jax.random.key) are stored as their uint32 key data and re-wrapped on restore.

Errors: `CorruptCheckpointError` (unreadable, incomplete or inconsistent files),
`ConfigMismatchError` (the checkpoint belongs to another config, env or policy), both subclasses of
`CheckpointError` (a RuntimeError; ConfigMismatchError is also a ValueError); a directory that
cannot be written raises `magic_mj.fileio.OutputDirError` (re-exported here).

`intact_steps` tells which checkpoints can be resumed from, and why the others cannot. The file
utilities (atomic writes, write probes, JSON) live in `magic_mj.fileio`; their names are
re-exported here for older callers.
"""

from __future__ import annotations

import os
import pathlib
import zlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj.fileio import (  # noqa: F401  (re-exported for older callers)
    OutputDirError,
    atomic_write_bytes,
    atomic_write_text,
    dumps,
    ensure_writable_dir,
    json_ready,
)

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """Base class of checkpoint problems."""


class CorruptCheckpointError(CheckpointError):
    """A checkpoint's files are unreadable, incomplete or don't match what they describe."""


class ConfigMismatchError(CheckpointError, ValueError):
    """A checkpoint was written by a run with another config, env or policy."""


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_storable(leaf: Any) -> np.ndarray:
    if _is_key(leaf):
        leaf = jax.random.key_data(leaf)
    return np.asarray(leaf)


def _storable_like(leaf: Any) -> jax.ShapeDtypeStruct:
    """The ShapeDtypeStruct that `_to_storable(leaf)` has, from a concrete or abstract leaf."""
    if _is_key(leaf):
        data = jax.eval_shape(jax.random.key_data, leaf)
        return jax.ShapeDtypeStruct(data.shape, data.dtype)
    return jax.ShapeDtypeStruct(np.shape(leaf), jnp.result_type(leaf))


def _crc32(arrays: Iterable[np.ndarray]) -> int:
    """Checksum of the arrays' bytes, shapes and dtypes, to detect silently damaged data."""
    crc = 0
    for a in arrays:
        a = np.ascontiguousarray(a)
        crc = zlib.crc32(f"{a.dtype.str}{a.shape}".encode(), crc)
        crc = zlib.crc32(a.view(np.uint8).reshape(-1) if a.size else b"", crc)
    return crc


def _leaf_name(i: int) -> str:
    return f"leaf_{i:06d}"


def config_differences(
    stored: Mapping[str, Any], current: Mapping[str, Any], ignore: Iterable[str] = (), prefix: str = ""
) -> list[str]:
    """'field: stored != current' lines for every differing (nested) field not in `ignore`."""
    ignore = set(ignore)
    out = []
    for k in sorted(set(stored) | set(current)):
        name = f"{prefix}{k}"
        if name in ignore:
            continue
        a, b = stored.get(k, "<missing>"), current.get(k, "<missing>")
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += config_differences(a, b, ignore, prefix=f"{name}.")
        elif json_ready(a) != json_ready(b):
            out.append(f"{name}: checkpoint has {a!r}, this run has {b!r}")
    return out


class Checkpointer:
    """Save and restore train states in `directory` (one subdirectory per update number)."""

    def __init__(self, directory: str | os.PathLike, *, max_to_keep: int | None = 3, read_only: bool = False):
        import orbax.checkpoint as ocp  # heavy import, only where checkpoints are used

        self._ocp = ocp
        self.directory = pathlib.Path(directory).absolute()
        if read_only:
            if not self.directory.is_dir():
                raise CorruptCheckpointError(f"no checkpoint directory at {str(self.directory)!r}")
        else:
            ensure_writable_dir(self.directory)
            # What a kill during a save leaves behind; removed here, synchronously (orbax's own
            # cleanup_tmp_directories runs in a background thread and may not have finished).
            import shutil

            for stale in self.directory.glob("*.orbax-checkpoint-tmp-*"):
                shutil.rmtree(stale, ignore_errors=True)
        # Reading opens the manager without orbax's read_only mode (which only logs warnings);
        # this class never saves or deletes when read_only is set.
        self.read_only = read_only
        options = ocp.CheckpointManagerOptions(
            max_to_keep=None if read_only else max_to_keep,
            create=not read_only,
            cleanup_tmp_directories=not read_only,
            # Synchronous saves: the checkpoint is complete (renamed in place) when save() returns.
            enable_async_checkpointing=False,
        )
        try:
            self._manager = ocp.CheckpointManager(
                self.directory, options=options, item_names=("state", "params", "meta")
            )
        except OSError as e:
            raise OutputDirError(f"cannot open checkpoint directory {str(self.directory)!r}: {e}") from e

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._manager.close()

    def steps(self) -> list[int]:
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        steps = self.steps()
        return steps[-1] if steps else None

    def _step_or_latest(self, step: int | None) -> int:
        steps = self.steps()
        if step is None:
            if not steps:
                raise CorruptCheckpointError(f"no checkpoint in {str(self.directory)!r}")
            return steps[-1]
        if step not in steps:
            raise CorruptCheckpointError(
                f"no checkpoint for update {step} in {str(self.directory)!r} (have {steps})"
            )
        return step

    def save(self, step: int, state: Any, params: Any, meta: Mapping[str, Any]) -> None:
        """Write checkpoint `step`: the full train `state`, the policy `params`, and JSON `meta`."""
        if self.read_only:
            raise CheckpointError(f"checkpoints in {str(self.directory)!r} were opened read-only")
        ocp = self._ocp
        leaves = jax.tree.leaves(state)
        flat = {_leaf_name(i): _to_storable(x) for i, x in enumerate(leaves)}
        meta = dict(
            json_ready(meta),
            format_version=FORMAT_VERSION,
            num_leaves=len(leaves),
            state_crc32=_crc32(flat[_leaf_name(i)] for i in range(len(leaves))),
        )
        args = ocp.args.Composite(
            state=ocp.args.StandardSave(flat),
            params=ocp.args.StandardSave(jax.tree.map(_to_storable, params)),
            meta=ocp.args.JsonSave(meta),
        )
        try:
            self._manager.save(step, args=args, force=True)
            self._manager.wait_until_finished()
        except OSError as e:
            raise OutputDirError(f"could not write checkpoint {step} to {str(self.directory)!r}: {e}") from e

    def read_meta(self, step: int | None = None) -> dict[str, Any]:
        step = self._step_or_latest(step)
        try:
            meta = self._manager.restore(
                step, args=self._ocp.args.Composite(meta=self._ocp.args.JsonRestore())
            ).meta
        except Exception as e:  # orbax/tensorstore raise many types for unreadable files
            raise CorruptCheckpointError(
                f"checkpoint {step} in {str(self.directory)!r} has unreadable metadata: {e}"
            ) from e
        if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION or "config" not in meta:
            raise CorruptCheckpointError(
                f"checkpoint {step} in {str(self.directory)!r} has invalid metadata (format_version "
                f"{meta.get('format_version') if isinstance(meta, dict) else None!r}, expected {FORMAT_VERSION})"
            )
        return meta

    def restore(self, like: Any, step: int | None = None) -> tuple[Any, dict[str, Any]]:
        """(state, meta) of checkpoint `step` (default latest), in the structure of `like`.

        `like` is a concrete or abstract (jax.eval_shape) train state of the same config; a leaf
        count, shape or dtype that doesn't match raises CorruptCheckpointError (compare configs
        first, with `check_meta`, to report a config mismatch instead).
        """
        ocp = self._ocp
        step = self._step_or_latest(step)
        meta = self.read_meta(step)
        leaves, treedef = jax.tree.flatten(like)
        if meta.get("num_leaves") != len(leaves):
            raise CorruptCheckpointError(
                f"checkpoint {step} holds {meta.get('num_leaves')} state arrays, this run's state has {len(leaves)}"
            )
        target = {_leaf_name(i): _storable_like(x) for i, x in enumerate(leaves)}
        try:
            restored = self._manager.restore(
                step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))
            ).state
        except Exception as e:
            raise CorruptCheckpointError(
                f"checkpoint {step} in {str(self.directory)!r} is corrupt or incomplete: {e}"
            ) from e
        arrays = [np.asarray(restored[_leaf_name(i)]) for i in range(len(leaves))]
        for i, arr in enumerate(arrays):
            want = target[_leaf_name(i)]
            if tuple(arr.shape) != tuple(want.shape) or arr.dtype != want.dtype:
                raise CorruptCheckpointError(
                    f"checkpoint {step}: array {i} is {arr.dtype}{list(arr.shape)}, expected {want.dtype}{list(want.shape)}"
                )
        if _crc32(arrays) != meta.get("state_crc32"):
            raise CorruptCheckpointError(
                f"checkpoint {step} in {str(self.directory)!r} is corrupt: its arrays don't match the checksum "
                "recorded when it was written"
            )
        out = [
            jax.random.wrap_key_data(jnp.asarray(a)) if _is_key(x) else jnp.asarray(a)
            for a, x in zip(arrays, leaves, strict=True)
        ]
        return jax.tree.unflatten(treedef, out), meta

    def restore_params(self, step: int | None = None, like: Any = None) -> Any:
        """The policy params of checkpoint `step` (default latest); in `like`'s structure if given,
        else as orbax stores them (nested dicts of arrays)."""
        ocp = self._ocp
        step = self._step_or_latest(step)
        self.read_meta(step)
        target = None if like is None else jax.tree.map(_storable_like, like)
        try:
            item = ocp.args.StandardRestore(target)
            params = self._manager.restore(step, args=ocp.args.Composite(params=item)).params
        except Exception as e:
            raise CorruptCheckpointError(
                f"checkpoint {step} in {str(self.directory)!r} has unreadable params: {e}"
            ) from e
        return jax.tree.map(jnp.asarray, params)


def check_meta(stored: Mapping[str, Any], current: Mapping[str, Any], ignore: Iterable[str] = ()) -> None:
    """Raise ConfigMismatchError listing what differs between a checkpoint's meta and this run's.

    Compares the config (except the `ignore`d fields, dotted names for nested ones), and the env and
    policy descriptions.
    """
    diffs = config_differences(stored.get("config", {}), current.get("config", {}), ignore, prefix="config.")
    for part in ("env", "policy"):
        diffs += config_differences(stored.get(part, {}), current.get(part, {}), prefix=f"{part}.")
    if diffs:
        raise ConfigMismatchError("checkpoint belongs to another run configuration:\n  " + "\n  ".join(diffs))


def resume_point(ckpt: Checkpointer, meta: Mapping[str, Any], init: Any, key: jax.Array, *, resume: bool,
                 out: str | os.PathLike, ignore: Iterable[str] = (), unit: str = "update") -> tuple[Any, int, dict] | None:  # fmt: skip
    """(state, latest step, its meta) of the run in `ckpt` to continue, or None for a fresh start.

    A directory that holds checkpoints without `resume` is refused (OutputDirError); a checkpoint
    of another configuration (except the `ignore`d fields) raises ConfigMismatchError. `init(key)`
    builds the state whose structure the checkpoint restores into (traced only, not run)."""
    latest = ckpt.latest_step()
    if latest is None:
        return None
    if not resume:
        raise OutputDirError(
            f"{str(out)!r} already holds checkpoints (latest {unit} {latest}); pass resume=True to "
            "continue that run or choose another output directory"
        )
    saved = ckpt.read_meta(latest)
    check_meta(saved, meta, ignore=ignore)
    state, _ = ckpt.restore(jax.eval_shape(init, key), latest)
    return state, latest, saved


def load_meta(run_or_checkpoint_dir: str | os.PathLike, step: int | None = None) -> dict[str, Any]:
    """The JSON meta (config, env and policy descriptions, counters) of a run's checkpoint."""
    with Checkpointer(_checkpoint_dir(run_or_checkpoint_dir), read_only=True) as ckpt:
        return ckpt.read_meta(step)


def load_params(run_or_checkpoint_dir: str | os.PathLike, step: int | None = None, like: Any = None) -> Any:
    """The policy params of a run's checkpoint (default latest); see Checkpointer.restore_params."""
    with Checkpointer(_checkpoint_dir(run_or_checkpoint_dir), read_only=True) as ckpt:
        return ckpt.restore_params(step, like)


def _checkpoint_dir(path: str | os.PathLike) -> pathlib.Path:
    """Accept a run directory (with checkpoints/) or the checkpoints directory itself."""
    path = pathlib.Path(path)
    return path / "checkpoints" if (path / "checkpoints").is_dir() else path


def resumable_step(
    directory: str | os.PathLike,
    like: Any,
    check: Callable[[dict[str, Any]], None] | None = None,
    step: int | None = None,
) -> tuple[int | None, list[tuple[int, str]]]:
    """(the checkpoint to resume from, [(newer step, why it is skipped)]) in `directory`.

    Without `step`: the newest checkpoint whose metadata reads and whose arrays restore in the
    structure of `like` and match their checksum; the damaged ones newer than it are listed with
    the reason. With `step`: that checkpoint (CorruptCheckpointError if it is missing or damaged),
    and the newer ones, listed as superseded. `check(meta)` may raise (e.g. ConfigMismatchError
    from `check_meta`); that is not a damage and is raised, not skipped. (None, []) when there is
    no checkpoint.
    """
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        if step is not None:
            raise CorruptCheckpointError(
                f"no checkpoint for update {step}: {str(directory)!r} does not exist"
            )
        return None, []
    with Checkpointer(directory, read_only=True) as ckpt:
        steps = ckpt.steps()
        if step is not None:
            if step not in steps:
                raise CorruptCheckpointError(
                    f"no checkpoint for update {step} in {str(directory)!r} (have {steps})"
                )
            meta = ckpt.read_meta(step)
            if check is not None:
                check(meta)
            ckpt.restore(like, step)
            return step, [(s, f"newer than the chosen update {step}") for s in steps if s > step]
        skipped = []
        for s in reversed(steps):
            try:
                meta = ckpt.read_meta(s)
                if check is not None:
                    check(meta)
                ckpt.restore(like, s)
            except CorruptCheckpointError as e:
                skipped.append((s, " ".join(str(e).split())))
                continue
            return s, skipped
        return None, skipped
