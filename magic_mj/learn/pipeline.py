"""Multi-phase training recipes with seeds side by side in one process.

A pipeline recipe (`train/soccer-3v2-gpu-10min.toml`) is a list of phases, each an ordinary recipe
(task, method, task overrides, train config), run one after the other under one wall-clock budget:

    magic-mj train --config train/soccer-3v2-gpu-10min.toml --out RUN [--seeds 0,1,2] [--resume]
    magic-mj eval --run RUN/best --episodes 1000          # one seed; RUN/seed<S>/best with several

Phase k starts from the parameters phase k-1 ended with (a fresh optimiser), so "kickstart from the
scripted attackers, then fine-tune under the barrier certificate" is one command. Every seed of
`seeds` trains in the same process as a `jax.vmap`ped axis of one compiled update: on one GPU this
is how several seeds share the card (separate processes time-slice it). The budget counts wall
time from the start, compiles included, over every call of a resumed run; phase k may run until
`sum(time_share[:k+1])` of the training budget (budget less the selection reserve) has passed, or
until its own `total_steps`, whichever comes first.

Run directory:
- `pipeline.json` (the recipe that ran), `state.json` (phase reached, wall time used);
- `phase<k>-<name>/checkpoints/`: the stacked train state of all seeds (resume);
- `seed<S>/metrics.csv`: one row per update of every phase (`phase`, `time_s` = pipeline wall
  time, cumulative `env_steps`), `seed<S>/candidates/u<N>/`: the last phase's kept parameters as
  exported policies, `seed<S>/best/`: the candidate chosen on validation episodes (`selection.json`);
- `best/` (one seed): a copy of `seed<S>/best/`; `summary.json`; `curves.png` (success against
  wall-clock seconds, every seed).
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import io
import json
import math
import pathlib
import shutil
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from magic_mj import config as config_lib
from magic_mj import fileio, runs

PIPELINE_KEYS = ("seeds", "lr_scales", "time_budget", "select", "phase")
PHASE_KEYS = (*runs.RECIPE_KEYS, "name", "time_share")
SELECT_KEYS = ("episodes", "candidates", "min_feasible", "mode", "reserve_s", "batch")
STATE_FILE = "state.json"


class PipelineError(ValueError):
    """A pipeline recipe or run directory that cannot be used; printed as one line."""


@dataclasses.dataclass(frozen=True)
class Selection:
    """How each seed's policy is chosen from the last phase's kept parameters."""

    episodes: int = 200
    """Validation episodes per candidate (seed `selection.VALIDATION_SEED`, never used by eval)."""
    candidates: int = 6
    """Parameters of the last phase kept for selection, every `checkpoint_every` updates."""
    min_feasible: float | None = None
    """Only candidates with at least this fraction of feasible control steps are eligible."""
    mode: str = "deterministic"
    reserve_s: float = 45.0
    """Seconds of the time budget kept for selection (phases stop this much earlier)."""
    batch: int = 200

    def __post_init__(self):
        if self.episodes < 1 or self.candidates < 1 or self.batch < 1:
            raise PipelineError("select: episodes, candidates and batch must be >= 1")
        if self.mode not in ("deterministic", "stochastic"):
            raise PipelineError(f"select: mode must be deterministic or stochastic, got {self.mode!r}")
        if self.min_feasible is not None and not 0 <= self.min_feasible <= 1:
            raise PipelineError(f"select: min_feasible must be in [0, 1], got {self.min_feasible}")
        if not (math.isfinite(self.reserve_s) and self.reserve_s >= 0):
            raise PipelineError(f"select: reserve_s must be a finite number >= 0, got {self.reserve_s}")


@dataclasses.dataclass(frozen=True)
class Phase:
    name: str
    recipe: runs.Recipe
    time_share: float
    """Fraction of the training budget (cumulative with the phases before) this phase may use."""


class Member(NamedTuple):
    """One run of the vmapped axis: a seed and a learning-rate factor."""

    seed: int
    lr_scale: float
    label: str
    """its folder in the run directory: seed<S>, or seed<S>-lr<x> in a learning-rate sweep"""


@dataclasses.dataclass(frozen=True)
class Pipeline:
    phases: tuple[Phase, ...]
    seeds: tuple[int, ...] = (0,)
    lr_scales: tuple[float, ...] = (1.0,)
    """Learning-rate factors searched side by side: every seed trains once per factor (each
    phase's lr and schedule times the factor), all in one vmapped program."""
    time_budget: float | None = None
    """Wall-clock seconds for the whole pipeline, compiles and selection included (None: none)."""
    select: Selection = Selection()

    @property
    def sweep(self) -> bool:
        return self.lr_scales != (1.0,)

    @property
    def members(self) -> tuple[Member, ...]:
        """seeds x lr_scales, seed-major; labelled seed<S> when no learning rate is swept."""
        return tuple(
            Member(s, x, f"seed{s}" if not self.sweep else f"seed{s}-lr{x:g}")
            for s in self.seeds
            for x in self.lr_scales
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "seeds": list(self.seeds),
            "lr_scales": list(self.lr_scales),
            "time_budget": self.time_budget,
            "select": dataclasses.asdict(self.select),
            "phase": [
                {"name": p.name, "time_share": p.time_share, **p.recipe.to_dict()} for p in self.phases
            ],
        }

    def with_overrides(self, seeds: Sequence[int] | None = None, time_budget: float | None = None,
                       train: Mapping[str, Any] | None = None, lr_scales: Sequence[float] | None = None) -> Pipeline:  # fmt: skip
        """The pipeline with other seeds, learning-rate factors, budget, or TrainConfig fields set in every phase."""
        phases = self.phases
        if train:
            phases = tuple(
                dataclasses.replace(p, recipe=dataclasses.replace(p.recipe, train=config_lib.replace(p.recipe.train, dict(train), where="train")))
                for p in phases
            )  # fmt: skip
        return _checked(
            dataclasses.replace(
                self,
                phases=phases,
                seeds=tuple(seeds) if seeds is not None else self.seeds,
                lr_scales=tuple(float(x) for x in lr_scales) if lr_scales is not None else self.lr_scales,
                time_budget=time_budget if time_budget is not None else self.time_budget,
            )
        )


def _checked(p: Pipeline) -> Pipeline:
    if not p.phases:
        raise PipelineError("a pipeline needs at least one [[phase]]")
    if not p.seeds or len(set(p.seeds)) != len(p.seeds) or any(s < 0 for s in p.seeds):
        raise PipelineError(f"seeds must be distinct integers >= 0, got {list(p.seeds)}")
    if (not p.lr_scales or len(set(p.lr_scales)) != len(p.lr_scales)
            or not all(math.isfinite(x) and x > 0 for x in p.lr_scales)):  # fmt: skip
        raise PipelineError(f"lr_scales must be distinct finite numbers > 0, got {list(p.lr_scales)}")
    if p.time_budget is not None and not (
        math.isfinite(p.time_budget) and p.time_budget > p.select.reserve_s
    ):
        raise PipelineError(f"time_budget must be a finite number of seconds above select.reserve_s "
                            f"({p.select.reserve_s}), got {p.time_budget}")  # fmt: skip
    names = [ph.name for ph in p.phases]
    if len(set(names)) != len(names):
        raise PipelineError(f"phase names must be distinct, got {names}")
    for k, ph in enumerate(p.phases):
        if ph.recipe.train is None:
            raise PipelineError(f"phase {ph.name!r} needs a [phase.train] table")
        if k > 0 and ph.recipe.init_from is not None:
            raise PipelineError(f"phase {ph.name!r}: only the first phase may have init_from (later ones start "
                                "from the phase before)")  # fmt: skip
        if not (math.isfinite(ph.time_share) and 0 < ph.time_share <= 1):
            raise PipelineError(f"phase {ph.name!r}: time_share must be in (0, 1], got {ph.time_share}")
        if k > 0 and ph.recipe.method != p.phases[0].recipe.method:
            raise PipelineError(
                "every phase must train the same method (parameters pass from phase to phase)"
            )
    if sum(ph.time_share for ph in p.phases) > 1 + 1e-9:
        raise PipelineError(f"phase time_shares add up to {sum(ph.time_share for ph in p.phases):.3g} > 1")
    return p


def is_pipeline(d: Mapping[str, Any]) -> bool:
    return isinstance(d, Mapping) and "phase" in d


def from_dict(d: Mapping[str, Any]) -> Pipeline:
    """A pipeline from its TOML/JSON table; PipelineError or ConfigError (one line) when malformed."""
    unknown = sorted(set(d) - set(PIPELINE_KEYS))
    if unknown:
        raise PipelineError(f"pipeline recipe has unknown keys {unknown}; valid: {list(PIPELINE_KEYS)}")
    raw_phases = d.get("phase")
    if not isinstance(raw_phases, list) or not all(isinstance(x, Mapping) for x in raw_phases):
        raise PipelineError("pipeline recipe: phase must be an array of tables ([[phase]])")
    phases = []
    for k, raw in enumerate(raw_phases):
        bad = sorted(set(raw) - set(PHASE_KEYS))
        if bad:
            raise PipelineError(f"phase {k}: unknown keys {bad}; valid: {list(PHASE_KEYS)}")
        name = config_lib.coerce(raw.get("name", f"phase{k}"), str, "name", f"phase {k}")
        share = config_lib.coerce(
            raw.get("time_share", 1.0 / len(raw_phases)), float, "time_share", f"phase {k}"
        )
        recipe = runs.Recipe.from_dict({key: v for key, v in raw.items() if key in runs.RECIPE_KEYS})
        phases.append(Phase(name=name, recipe=recipe, time_share=float(share)))
    sel = d.get("select", {})
    if not isinstance(sel, Mapping):
        raise PipelineError("pipeline recipe: select must be a table")
    bad = sorted(set(sel) - set(SELECT_KEYS))
    if bad:
        raise PipelineError(f"select: unknown keys {bad}; valid: {list(SELECT_KEYS)}")
    select = config_lib.replace(Selection(), dict(sel), where="select")
    seeds = d.get("seeds", [0])
    if not isinstance(seeds, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise PipelineError(f"seeds must be a list of integers, got {seeds!r}")
    scales = d.get("lr_scales", [1.0])
    if not isinstance(scales, list) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in scales
    ):
        raise PipelineError(f"lr_scales must be a list of numbers, got {scales!r}")
    budget = d.get("time_budget")
    if budget is not None:
        budget = float(config_lib.coerce(budget, float, "time_budget", "pipeline"))
    return _checked(Pipeline(phases=tuple(phases), seeds=tuple(seeds), lr_scales=tuple(float(x) for x in scales),
                             time_budget=budget, select=select))  # fmt: skip


def load(path: str | pathlib.Path) -> Pipeline:
    return from_dict(runs.load_recipe_dict(path))


def is_pipeline_file(path: str | pathlib.Path | None) -> bool:
    if path is None:
        return False
    try:
        return is_pipeline(runs.load_recipe_dict(path))
    except Exception:  # unreadable: the ordinary recipe path reports it
        return False


# --- running ------------------------------------------------------------------------------------


def _member_dir(out: pathlib.Path, label: str) -> pathlib.Path:
    return out / label


def _phase_dir(out: pathlib.Path, k: int, phase: Phase) -> pathlib.Path:
    return out / f"phase{k}-{phase.name}"


class _MemberLog:
    """<member>/metrics.csv (seed<S>, or seed<S>-lr<x>), rewritten atomically at each flush (the
    union of every phase's columns)."""

    def __init__(self, path: pathlib.Path, keep_until: tuple[int, int] | None):
        self.path = path
        self.rows: list[dict[str, float]] = []
        if path.is_file() and keep_until is not None:
            _, rows = fileio.read_metrics_csv(path, drop_torn_tail=True)
            phase, update = keep_until
            self.rows = [r for r in rows if (r["phase"], r["phase_update"]) <= (phase, update)]

    def log(self, row: dict[str, float]) -> None:
        self.rows.append(row)

    def flush(self) -> None:
        cols: list[str] = []
        for r in self.rows:
            cols.extend(k for k in r if k not in cols)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, restval="nan")
        w.writeheader()
        w.writerows(self.rows)
        fileio.atomic_write_text(self.path, buf.getvalue())

    def last_success(self) -> tuple[float | None, float | None]:
        """(last logged training success, best so far) of the current phase's rows."""
        vals = [r.get("success", math.nan) for r in self.rows]
        finite = [v for v in vals if math.isfinite(v)]
        return (finite[-1] if finite else None, max(finite) if finite else None)


def run_pipeline(pipeline: Pipeline, out: str | pathlib.Path, *, resume: bool = False, progress: bool = True,
                 report=print) -> dict[str, Any]:  # fmt: skip
    """Run (or with resume, continue) `pipeline` in `out`; returns summary.json's content."""
    t_call = time.perf_counter()
    out = pathlib.Path(out)
    state_path = out / STATE_FILE
    if resume:
        if not state_path.is_file():
            raise PipelineError(f"{str(out)!r} holds no pipeline run to resume (no {STATE_FILE})")
        saved = json.loads((out / "pipeline.json").read_text())
        if saved != json.loads(json.dumps(fileio.json_ready(pipeline.to_dict()))):
            # A resumed pipeline continues as recorded; only the budget may be given anew.
            pipeline = dataclasses.replace(from_dict(saved), time_budget=pipeline.time_budget)
        st = json.loads(state_path.read_text())
    else:
        if out.exists() and any(out.iterdir()):
            raise PipelineError(
                f"{str(out)!r} is not empty: give a new --out, or --resume to continue the run there"
            )
        fileio.ensure_writable_dir(out)
        fileio.atomic_write_text(
            out / "pipeline.json", json.dumps(fileio.json_ready(pipeline.to_dict()), indent=2)
        )
        st = {"phase": 0, "elapsed_s": 0.0, "phases": [], "finished": False}
        fileio.atomic_write_text(state_path, json.dumps(st))
    from magic_mj import rundir

    rundir.acquire_lock(out)  # one writer per run directory (a live trainer's pid in train.lock)
    try:
        elapsed0 = float(st["elapsed_s"])

        def wall() -> float:
            return elapsed0 + time.perf_counter() - t_call

        def save_state(**changes) -> None:
            st.update(changes, elapsed_s=wall())
            fileio.atomic_write_text(state_path, json.dumps(fileio.json_ready(st)))

        budget = pipeline.time_budget
        train_budget = None if budget is None else budget - pipeline.select.reserve_s
        shares = np.cumsum([p.time_share for p in pipeline.phases])
        params = None
        todo = [k for k in range(len(pipeline.phases)) if k >= st["phase"]]
        # Every phase still to run is built and compiled at once in background threads: the later
        # phases' compiles overlap the earlier phases' training.
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(len(todo), 1) + 1) as pool:
            programs = {k: pool.submit(_prepare, pipeline, k) for k in todo}
            last_k = len(pipeline.phases) - 1
            runner = (
                pool.submit(_selection_runner, pipeline, programs[last_k]) if last_k in programs else None
            )
            for k in todo:
                deadline = (
                    None
                    if train_budget is None
                    else train_budget * (1.0 if k == len(pipeline.phases) - 1 else shares[k])
                )
                info, params = _run_phase(pipeline, k, out, params, wall, deadline, resume and k == st["phase"], progress,
                                          report, programs[k].result())  # fmt: skip
                st["phases"] = [*st["phases"][:k], info]
                save_state(phase=k + 1)
            runner = runner.result() if runner is not None else None
        selection = _select(pipeline, out, progress, report, runner)
        save_state(finished=True)
        summary = _summary(pipeline, out, st, selection, wall())
        fileio.atomic_write_text(out / "summary.json", json.dumps(fileio.json_ready(summary), indent=2))
        _plot(pipeline, out)
        return summary
    finally:
        rundir.release_lock(out)


def _stack_keys(members: Sequence[Member]):
    """One key per member from its seed: the factors of one seed start from the same draws."""
    import jax
    import jax.numpy as jnp

    return jnp.stack([jax.random.key(m.seed) for m in members])


def _with_scales(pipeline: Pipeline, opt_state):
    """The stacked optimiser state with each member's learning-rate factor (a sweep only)."""
    if not pipeline.sweep:
        return opt_state
    import jax
    import jax.numpy as jnp

    from magic_mj.learn import train as train_lib

    scales = jnp.asarray([m.lr_scale for m in pipeline.members], jnp.float32)
    return jax.vmap(train_lib.set_lr_scale)(opt_state, scales)


@dataclasses.dataclass
class _Programs:
    """One phase's experiment and compiled programs (built ahead, in a background thread)."""

    exp: Any
    fns: Any
    optimizer: Any
    init: Any
    """compiled: stacked keys [S] -> stacked TrainState"""
    chunk: Any
    """compiled: stacked TrainState -> (state, metrics [updates_per_chunk, S, ...]), donating its input"""
    chunk_fn: Any
    """the jitted chunk builder for other lengths (a run's last chunk)"""
    compile_s: float
    params_like: Any = None
    """one seed's parameters as `jax.ShapeDtypeStruct`s (what selection compiles its episodes for)"""


def _prepare(pipeline: Pipeline, k: int) -> _Programs:
    """Build phase k and compile its init and its chunk of `updates_per_chunk` updates. XLA
    compiles without the GIL, so phase k+1 compiles on the host while phase k trains on the GPU."""
    import jax

    from magic_mj.learn import train as train_lib

    t0 = time.perf_counter()
    exp = runs.assemble(pipeline.phases[k].recipe)
    cfg = exp.recipe.train
    fns = train_lib.make_train(
        cfg, exp.env, exp.policy, link_mask_fn=exp.link_mask_fn, lr_scale_slot=pipeline.sweep
    )
    vinit, vupdate = jax.vmap(fns.init), jax.vmap(fns.update)
    keys = _stack_keys(pipeline.members)
    init = jax.jit(vinit).lower(keys).compile()

    def chunk_fn(n):
        return jax.jit(lambda s: jax.lax.scan(lambda c, _: vupdate(c), s, None, length=n), donate_argnums=0)

    like = jax.eval_shape(vinit, keys)
    chunk = chunk_fn(cfg.updates_per_chunk).lower(like).compile()
    one = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), like.params)
    return _Programs(exp, fns, train_lib.make_optimizer(cfg, pipeline.sweep), init, chunk, chunk_fn,
                     time.perf_counter() - t0, one)  # fmt: skip


def _selection_runner(pipeline: Pipeline, programs: concurrent.futures.Future):
    """The validation-episode runner of the last phase, its episodes compiled ahead (in a
    background thread, while the phases train) so that selection spends its reserve on episodes."""
    prog = programs.result()
    runner = _validation_runner(pipeline.select, prog.exp)
    runner.compile_ahead(prog.params_like)
    return runner


def _validation_runner(sel: Selection, exp):
    """`run(params, seed)`: `sel.episodes` validation episodes of `exp`'s policy, acting as eval does."""
    from magic_mj import acting

    det = sel.mode == "deterministic"
    return acting.episode_runner(exp.env, lambda p: runs.run_actor(exp, p, det), sel.episodes,
                                 batch=min(sel.batch, sel.episodes))  # fmt: skip


def _run_phase(pipeline, k, out, prev_params, wall, deadline, resuming, progress, report, programs):
    """Train phase k for every member (seed, learning-rate factor) at once; returns (phase info,
    final stacked params)."""
    import jax

    from magic_mj.learn import checkpoint as ckpt_lib
    from magic_mj.learn import train as train_lib

    phase = pipeline.phases[k]
    members = pipeline.members
    labels = [m.label for m in members]
    last = k == len(pipeline.phases) - 1
    exp = programs.exp
    cfg = exp.recipe.train
    meta = {"config": train_lib.config_to_dict(cfg), "phase": k, "seeds": list(pipeline.seeds),
            "lr_scales": list(pipeline.lr_scales)}  # fmt: skip
    ckpt = ckpt_lib.Checkpointer(_phase_dir(out, k, phase) / "checkpoints", max_to_keep=2)
    try:
        state, start_u = _start_state(pipeline, k, programs, ckpt, prev_params, resuming)
        logs = {
            s: _MemberLog(_member_dir(out, s) / "metrics.csv", (k, start_u) if resuming else (k, 0))
            for s in labels
        }
        for s in labels:
            _member_dir(out, s).mkdir(parents=True, exist_ok=True)
        base_steps = {s: (logs[s].rows[-1]["env_steps"] if logs[s].rows else 0.0) for s in labels}
        base_updates = {s: (logs[s].rows[-1]["update"] if logs[s].rows else 0.0) for s in labels}
        chunk_fns: dict[int, Any] = {cfg.updates_per_chunk: programs.chunk}

        def chunk(n):
            if n not in chunk_fns:
                chunk_fns[n] = programs.chunk_fn(n)
            return chunk_fns[n]

        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.num_updates, initial=start_u, unit="upd", desc=f"{phase.name}", disable=not progress,
                   dynamic_ncols=True)  # fmt: skip
        u, t_phase0, stopped_by = start_u, wall(), "total_steps"
        try:
            while u < cfg.num_updates:
                if deadline is not None and wall() >= deadline:
                    stopped_by = "time_budget"
                    break
                n = min(
                    cfg.updates_per_chunk,
                    cfg.num_updates - u,
                    cfg.checkpoint_every - u % cfg.checkpoint_every,
                )
                t0 = time.perf_counter()
                state, metrics = chunk(n)(state)
                metrics = jax.device_get(metrics)  # leaves [n, S, ...]
                dt = time.perf_counter() - t0
                now = wall()
                _log_chunk(metrics, n, dt, now, k, u, labels, logs, base_steps, base_updates)
                u += n
                bar.update(n)
                lasts = [logs[s].last_success() for s in labels]
                bar.set_postfix_str(_postfix(lasts, now))
                if u % cfg.checkpoint_every == 0 or u >= cfg.num_updates:
                    _checkpoint(
                        ckpt, u, state, meta, logs, members, out, exp, last, pipeline.select.candidates
                    )
            else:
                stopped_by = "total_steps"
        finally:
            bar.close()
        if u % cfg.checkpoint_every != 0 and u < cfg.num_updates or u == start_u:
            _checkpoint(ckpt, u, state, meta, logs, members, out, exp, last, pipeline.select.candidates)
        last_succ = {s: logs[s].last_success() for s in labels}
        report(f"phase {phase.name}: {u} updates, stopped by {stopped_by} at {wall():.0f} s; training success "
               + ", ".join(f"{s} last {_pct(a)} best {_pct(b)}" for s, (a, b) in last_succ.items()))  # fmt: skip
        info = {"name": phase.name, "updates": u, "stopped_by": stopped_by, "started_s": t_phase0, "ended_s": wall(),
                "build_and_compile_s": programs.compile_s,
                "env_steps": {s: base_steps[s] for s in labels},
                "train_success_last": {s: last_succ[s][0] for s in labels},
                "train_success_best": {s: last_succ[s][1] for s in labels}}  # fmt: skip
        return info, state.params
    finally:
        ckpt.close()


def _start_state(pipeline, k, programs, ckpt, prev_params, resuming):
    """(stacked TrainState, updates done) phase k starts from: its newest checkpoint when resuming,
    else a fresh state holding the previous phase's parameters (or the first phase's init_from)."""
    import jax

    state = programs.init(_stack_keys(pipeline.members))
    state = state.replace(opt_state=_with_scales(pipeline, state.opt_state))
    latest = ckpt.latest_step() if resuming else None
    if latest is not None:
        state, _ = ckpt.restore(jax.eval_shape(lambda: state), latest)
        return state, latest
    init = prev_params
    if init is None and pipeline.phases[k].recipe.init_from is not None:
        one = runs.init_params(programs.exp)
        init = jax.tree.map(lambda x: jax.numpy.stack([x] * len(pipeline.members)), one)
    if init is not None:
        opt = _with_scales(pipeline, jax.jit(jax.vmap(programs.optimizer.init))(init))
        state = state.replace(params=init, opt_state=opt)
    return state, 0


def _log_chunk(metrics, n, dt, now, k, u, labels, logs, base_steps, base_updates) -> None:
    """One row per update of the chunk just run (metrics leaves [n, members, ...]) in every
    member's log, env steps and update numbers carried on across phases."""
    for si, s in enumerate(labels):
        for i in range(n):
            row = _row(metrics, i, si, dt / n)
            base_steps[s] += row.pop("batch_env_steps")
            base_updates[s] += 1
            logs[s].log({"phase": float(k), "phase_update": float(u + i + 1), "update": base_updates[s],
                         "env_steps": base_steps[s], "time_s": now, **row})  # fmt: skip


def _pct(v):
    return "-" if v is None else f"{100 * v:.1f}%"


def _postfix(lasts, now) -> str:
    last = [a for a, _ in lasts if a is not None]
    best = [b for _, b in lasts if b is not None]
    if not last:
        return f"success - {now:.0f} s"
    return f"success last {100 * np.mean(last):.1f}% best {100 * max(best):.1f}% {now:.0f} s"


def _row(metrics, i, si, dt) -> dict[str, float]:
    row = {
        "env_sps": float(metrics["batch_env_steps"][i, si]) / dt,
        "batch_env_steps": float(metrics["batch_env_steps"][i, si]),
    }
    for key, v in metrics.items():
        if key == "density":
            for r in range(v.shape[-1]):
                row[f"density_r{r}"] = float(v[i, si, r])
        elif key not in ("agent_steps", "batch_env_steps"):
            row[key] = float(v[i, si])
    return row


def _checkpoint(ckpt, u, state, meta, logs, members, out, exp, last, keep) -> None:
    """The stacked state (resume), every member's metrics.csv, and in the last phase each member's
    parameters as a candidate policy (the newest `keep` kept)."""
    import jax
    from flax import serialization

    for m in members:
        logs[m.label].flush()
    ckpt.save(u, state, jax.tree.map(lambda x: x[0], state.params), {**meta, "update": u})
    if not last:
        return
    for si, m in enumerate(members):
        cand = _member_dir(out, m.label) / "candidates"
        dest = cand / f"u{u:06d}"
        dest.mkdir(parents=True, exist_ok=True)
        train = dataclasses.replace(exp.recipe.train, seed=m.seed, lr=exp.recipe.train.lr * m.lr_scale)
        recipe = dataclasses.replace(exp.recipe, train=train, init_from=None)
        runs.write_recipe(dest, recipe)
        params = jax.tree.map(lambda x, si=si: np.asarray(x[si]), state.params)
        fileio.atomic_write_bytes(dest / "params.msgpack", serialization.to_bytes(params))
        for old in sorted(p for p in cand.iterdir() if p.is_dir())[:-keep]:
            shutil.rmtree(old, ignore_errors=True)


def _select(pipeline: Pipeline, out: pathlib.Path, progress: bool, report, runner=None) -> dict[str, Any]:
    """Each seed's candidates on validation episodes; the best (by success, feasible enough, later
    on ties) exported to seed<S>/best (and best/ with one seed). `runner`: the episode runner
    compiled ahead (`_selection_runner`), else one is built here."""
    from magic_mj import evaluate, selection

    sel = pipeline.select
    result = {}
    for member in pipeline.members:
        s = member.label
        cands = sorted(
            p for p in (_member_dir(out, s) / "candidates").iterdir() if (p / "params.msgpack").is_file()
        )
        if not cands:
            raise PipelineError(f"{s}: no candidate parameters to select from")
        rows = []
        for c in cands:
            loaded = runs.load_run(c)
            if runner is None:  # a resumed run whose phases had all ended: nothing compiled ahead
                runner = _validation_runner(sel, loaded.experiment)
            m = runner(loaded.params, selection.VALIDATION_SEED).metrics
            row = {"candidate": c.name, "success": float(np.mean(m["success"]))}
            if "control_steps" in m:
                row["feasible"] = evaluate.feasibility_rates(m)["clean_step_rate"]
            rows.append(row)
        ok = [
            r for r in rows if sel.min_feasible is None or r.get("feasible", 1.0) >= sel.min_feasible
        ] or rows
        best = max(ok, key=lambda r: (r["success"], r["candidate"]))
        dest = _member_dir(out, s) / "best"
        if dest.exists():
            shutil.rmtree(dest)
        shutil.copytree(_member_dir(out, s) / "candidates" / best["candidate"], dest)
        choice = {"member": s, "seed": member.seed, "lr_scale": member.lr_scale, "episodes": sel.episodes, "mode": sel.mode, "validation_seed": selection.VALIDATION_SEED,
                  "min_feasible": sel.min_feasible, "selected": best, "candidates": rows}  # fmt: skip
        fileio.atomic_write_text(dest / "selection.json", json.dumps(choice, indent=2))
        result[str(s)] = choice
        report(
            f"{s}: selected {best['candidate']} ({_pct(best['success'])} of {sel.episodes} validation episodes)"
        )
    if len(pipeline.members) == 1:
        dest = out / "best"
        if dest.exists():
            shutil.rmtree(dest)
        shutil.copytree(_member_dir(out, pipeline.members[0].label) / "best", dest)
    return result


def _device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', str(d))}"


def _summary(pipeline, out, st, selection, wall_s) -> dict[str, Any]:
    return {
        "pipeline": pipeline.to_dict(),
        "device": _device(),
        "wall_s": wall_s,
        "phases": st["phases"],
        "selection": selection,
        "best": {m.label: str(_member_dir(out, m.label) / "best") for m in pipeline.members},
    }


def _plot(pipeline: Pipeline, out: pathlib.Path) -> None:
    """curves.png: training success of every seed against wall-clock seconds, phases marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for s in [m.label for m in pipeline.members]:
        path = _member_dir(out, s) / "metrics.csv"
        if not path.is_file():
            continue
        _, rows = fileio.read_metrics_csv(path)
        t = [r["time_s"] for r in rows]
        ax.plot(t, [r.get("success", math.nan) for r in rows], label=s, lw=1)
        for a, b in zip(rows, rows[1:], strict=False):
            if b["phase"] != a["phase"]:
                ax.axvline(b["time_s"], color="grey", ls=":", lw=0.8)
    ax.set_xlabel("wall-clock seconds (compiles included)")
    ax.set_ylabel("training success (episodes ending in the update)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fileio.save_figure(fig, out / "curves.png")
    plt.close(fig)
