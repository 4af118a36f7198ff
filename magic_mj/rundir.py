"""A training run directory, and how `magic-mj train` starts or resumes one without losing it.

    plan = rundir.plan_training(requested, out, resume=True)   # every check; writes nothing
    plan.commit(report=print)                                   # then: the writes, in one place
    train.run_training(plan.experiment.recipe.train, plan.experiment.env, ..., resume=plan.resume)

`requested` is what the user gave (a recipe table from --config and the flags), never filled with
defaults, so that a resume can tell what was asked for:

- a new run: `out` must not hold a run yet (no recipe.json, no checkpoint);
- `--resume`: `out` must hold a run (refused otherwise: no silent fresh start); the run's own
  `recipe.json` is the base; every requested value must agree with it,
  except the fields a resumed run may change (`train.RESUMABLE_FIELDS`: total_steps,
  checkpoint_every, ...); the checkpoint resumed from is the newest intact one (or `resume_step`);
  damaged and newer checkpoints are moved out of `checkpoints/` (to `damaged_checkpoints/` and
  `superseded_checkpoints/`), never deleted; `metrics.csv` is cut back to the rows of the
  checkpoint resumed from.

Nothing is written before every check has passed, so a refused command leaves the directory as
it was. One writer per run: `commit` takes the lock file `train.lock` (the trainer's pid; a lock
whose process has ended is stale and replaced), and a directory another live trainer holds is
refused. `recipe.json` is written once for a new run, and on a resume only when a resumable field
changed, so it always describes what ran.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil
from collections.abc import Callable, Mapping
from typing import Any

from magic_mj import config as config_lib
from magic_mj import fileio, runs


class RunDirError(ValueError):
    """The run directory does not allow what was asked (one line)."""


def checkpoint_steps(out: pathlib.Path) -> list[int]:
    """Update numbers of the checkpoints in `out/checkpoints` (by directory name; no orbax)."""
    d = pathlib.Path(out) / "checkpoints"
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def holds_run(out: pathlib.Path) -> bool:
    return (pathlib.Path(out) / "recipe.json").is_file() or bool(checkpoint_steps(out))


LOCK_NAME = "train.lock"
"""The run directory's lock file: the pid of the `magic-mj train` writing it (`acquire_lock`)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except OSError:
        return False
    return True


def lock_holder(out: str | os.PathLike) -> int | None:
    """The pid of the live process (other than this one) that holds `out`'s lock, or None (no
    lock, or a stale one: its process has ended)."""
    try:
        text = (pathlib.Path(out) / LOCK_NAME).read_text().strip()
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
        return None
    except OSError:
        return None
    pid = int(text) if text.isdigit() else None
    if pid is None or pid == os.getpid() or not _pid_alive(pid):
        return None
    return pid


def _held_error(out: pathlib.Path, pid: int) -> RunDirError:
    return RunDirError(f"--out {str(out)!r} is being written by another `magic-mj train` (pid {pid}, lock "
                       f"{str(out / LOCK_NAME)!r}); wait for it to end, or stop it, before resuming")  # fmt: skip


def acquire_lock(out: str | os.PathLike) -> pathlib.Path:
    """Take `out`'s lock for this process (its pid in `out/train.lock`, created exclusively);
    a stale lock (its process ended) is replaced. RunDirError when a live process holds it."""
    out = pathlib.Path(out)
    path = out / LOCK_NAME
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            pid = lock_holder(out)
            if pid is not None:
                raise _held_error(out, pid) from None
            path.unlink(missing_ok=True)  # stale: its process has ended
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        return path
    raise RunDirError(f"cannot take the lock {str(path)!r}: other processes keep taking it")


def release_lock(out: str | os.PathLike) -> None:
    """Remove `out`'s lock if this process holds it."""
    path = pathlib.Path(out) / LOCK_NAME
    try:
        if path.read_text().strip() == str(os.getpid()):
            path.unlink()
    except OSError:
        pass


def merge(base: Mapping[str, Any], given: Mapping[str, Any]) -> dict[str, Any]:
    """`given` recipe values over `base`: tables merge key by key (train, train.ppo, overrides);
    a train table naming another learner starts from that learner's defaults."""
    out = {k: v for k, v in base.items() if v is not None}
    for key, value in given.items():
        old = out.get(key)
        if key == "train" and isinstance(old, Mapping) and isinstance(value, Mapping):
            if "learner" in value and value["learner"] != old.get("learner", "reinforce"):
                old = {}
            merged = dict(old)
            for k, v in value.items():
                merged[k] = (
                    {**merged[k], **v} if isinstance(v, Mapping) and isinstance(merged.get(k), Mapping) else v
                )
            out[key] = merged
        elif (
            key in ("task_overrides", "policy_overrides")
            and isinstance(old, Mapping)
            and isinstance(value, Mapping)
        ):
            out[key] = {**old, **value}
        else:
            out[key] = value
    return out


@dataclasses.dataclass
class TrainingPlan:
    """What `plan_training` decided; `commit` does its writes."""

    out: pathlib.Path
    experiment: runs.Experiment
    resume: bool
    resume_from: int | None
    """Checkpoint update to resume from (None: start fresh)."""
    moves: list[tuple[int, str, str]] = dataclasses.field(default_factory=list)
    """(step, reason, destination folder name) of checkpoints taken out of checkpoints/."""

    def commit(self, report: Callable[[str], Any] = print, lock: bool = True) -> None:
        """Create the directory, take its lock (`acquire_lock`; released by `release_lock`), set
        checkpoints aside, cut metrics.csv, write recipe.json."""
        fileio.ensure_writable_dir(self.out)
        if lock:
            acquire_lock(self.out)
        for step, reason, folder in self.moves:
            dest = _free_name(self.out / folder / str(step))
            dest.parent.mkdir(exist_ok=True)
            shutil.move(str(self.out / "checkpoints" / str(step)), str(dest))
            report(f"resume: skipped checkpoint {step} ({reason}); moved it to {dest}")
        if self.resume_from is not None or self.resume:
            dropped = fileio.truncate_metrics_csv(self.out / "metrics.csv", self.resume_from or 0)
            if dropped:
                report(f"resume: dropped {dropped} metrics.csv row(s) after update {self.resume_from or 0}")
        runs.write_recipe(self.out, self.experiment.recipe)


def _free_name(path: pathlib.Path) -> pathlib.Path:
    k, candidate = 1, path
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.{k}")
        k += 1
    return candidate


def plan_training(requested: Mapping[str, Any], out: str | pathlib.Path, *, resume: bool = False,
                  resume_step: int | None = None) -> TrainingPlan:  # fmt: skip
    """Check everything `magic-mj train` was asked; raise (RunDirError, ConfigError, ...) with one
    line, writing nothing. See the module docstring."""
    out = pathlib.Path(out)
    if resume_step is not None and not resume:
        raise RunDirError("--resume-step needs --resume")
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {str(out)!r} is a file, not a run directory")
    if not resume and holds_run(out):
        steps = checkpoint_steps(out)
        what = f"checkpoints up to update {steps[-1]}" if steps else "a recipe.json"
        raise RunDirError(f"--out {str(out)!r} already holds a run ({what}); pass --resume to continue it, "
                          "or choose another --out")  # fmt: skip
    holder = lock_holder(out)
    if holder is not None:
        raise _held_error(out, holder)
    if resume and not holds_run(out):
        what = "does not exist" if not out.exists() else "holds no run (no recipe.json, no checkpoint)"
        raise RunDirError(f"--resume: {str(out)!r} {what}; drop --resume to start a new run there")
    own = (out / "recipe.json").is_file() and resume
    base = runs.load_recipe_dict(out / "recipe.json") if own else {}
    recipe = runs.Recipe.from_dict(merge(base, requested))
    if own:
        _check_agrees(runs.Recipe.from_dict(base), recipe)
    experiment = runs.assemble(recipe)
    runs.check_fits_memory(experiment)
    plan = TrainingPlan(out=out, experiment=experiment, resume=resume, resume_from=None)
    if resume and checkpoint_steps(out):
        _choose_checkpoint(plan, resume_step)
    elif resume_step is not None:
        raise RunDirError(f"--resume-step {resume_step}: {str(out)!r} has no checkpoints")
    return plan


def _resumable() -> tuple[str, ...]:
    from magic_mj.learn.train import RESUMABLE_FIELDS

    return RESUMABLE_FIELDS


def _check_agrees(own: runs.Recipe, asked: runs.Recipe) -> None:
    """RunDirError naming the first value of `asked` that differs from the run's own recipe."""
    from magic_mj.learn import checkpoint as ckpt_lib

    ignore = {"train." + f.removeprefix("config.") for f in _resumable()}
    a, b = fileio.json_ready(own.to_dict()), fileio.json_ready(asked.to_dict())
    diffs = ckpt_lib.config_differences(a, b, ignore=ignore)
    if diffs:
        first = (
            diffs[0]
            .replace("checkpoint has", "the run's recipe has")
            .replace("this run has", "this command asks")
        )
        more = f" (and {len(diffs) - 1} more)" if len(diffs) > 1 else ""
        raise RunDirError(f"--resume: {first}{more}; drop the flag to continue the run as recorded, "
                          "or start a new run in another --out")  # fmt: skip


def _choose_checkpoint(plan: TrainingPlan, resume_step: int | None) -> None:
    """Find the checkpoint to resume from (meta must match this run's config; arrays intact)."""
    import jax

    from magic_mj.learn import checkpoint as ckpt_lib
    from magic_mj.learn import train as train_lib

    exp = plan.experiment
    cfg = exp.recipe.train
    fns = train_lib.make_train(cfg, exp.env, exp.policy, link_mask_fn=exp.link_mask_fn)
    like = jax.eval_shape(fns.init, jax.random.key(cfg.seed))
    meta = train_lib.run_meta(cfg, exp.env, exp.policy)

    def check(saved):
        try:
            ckpt_lib.check_meta(saved, meta, ignore=_resumable())
        except ckpt_lib.ConfigMismatchError as e:
            lines = str(e).splitlines()
            raise RunDirError(f"--resume: the checkpoints belong to another configuration ({lines[-1].strip()}"
                              f"{'' if len(lines) <= 2 else f', and {len(lines) - 2} more'})") from None  # fmt: skip

    step, skipped = ckpt_lib.resumable_step(plan.out / "checkpoints", like, check, resume_step)
    if step is None:
        why = "; ".join(f"{s}: {r}" for s, r in skipped)
        raise RunDirError(f"--resume: no intact checkpoint in {str(plan.out / 'checkpoints')!r} ({why})")
    folder = "damaged_checkpoints" if resume_step is None else "superseded_checkpoints"
    plan.resume_from = step
    plan.moves = [(s, r, folder) for s, r in skipped]


def requested_recipe(config_path: str | None, flags: Mapping[str, Any]) -> dict[str, Any]:
    """The recipe table a train command asks for: the --config file's table, then the flags
    (`flags` may hold task, method, train, task_overrides, policy_overrides; None = not given)."""
    base = runs.load_recipe_dict(config_path) if config_path else {}
    given = {k: v for k, v in flags.items() if v is not None and v != {}}
    return merge(base, given)


def parse_train_overrides(items, what: str = "train") -> dict[str, Any]:
    """`--train-override key=value` strings typed by TrainConfig's annotations."""
    from magic_mj.learn.train import TrainConfig

    return config_lib.parse_overrides(TrainConfig, items, what)


def parse_free_overrides(items, what: str) -> dict[str, Any]:
    """`key=value` strings for a config class not known yet (task, policy): JSON where it parses,
    else the text; typed when the config is built."""
    return {k: config_lib.parse_text(k, raw) for k, raw in config_lib.parse_pairs(items, what).items()}
