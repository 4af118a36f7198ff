"""Zero-shot / few-shot testing of multi-task policies on unseen team sizes (thesis section 4.5.2:
Tables 4.3-4.4, Figures 4.3-4.4).

No update happens: a saved multi-task run acts on an unseen task for `batches` batches of
`episodes` sequential episodes (the thesis: 100 x 10). MT policies (MT-MAGIC, MT-TarMAC-IC3Net)
start every episode from the initial carry; a Meta-MAGIC policy runs each batch as one meta-episode
of `episodes` episodes (`tasks.meta.MetaEnv`: meta-state inputs, hidden state kept across the
episodes), so "k-shot" is episode k of the batch. Per unseen task and metric: the mean over all
batches x episodes episodes with the standard error over batches, and the per-episode curve (episode
k's mean and standard error over batches), the thesis's Figures 4.3/4.4.

    magic-mj zeroshot --run runs/mt --task grid-pp-medium:n_predators=3 grid-pp-medium:n_predators=8
    magic-mj zeroshot --run runs/mt              # the recipe's [[unseen]] tasks
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from magic_mj import acting, fileio
from magic_mj.acting import initial_carry as batched_initial_carry
from magic_mj.acting import tree_where
from magic_mj.learn import checkpoint as ckpt_lib
from magic_mj.learn import multitask
from magic_mj.policies.base import Policy
from magic_mj.tasks.meta import MetaConfig, MetaEnv


def sequential_episodes(
    env: MetaEnv, policy: Policy, params: Any, key: jax.Array, batches: int, *, keep_carry: bool,
    deterministic: bool = False, bound: str = "tanh",
) -> dict[str, jax.Array]:  # fmt: skip
    """Each inner episode's metrics, metric -> [batches, env.config.episodes].

    `env` is a MetaEnv of `episodes` episodes; `keep_carry` False resets the policy carry at every
    inner episode's start (MT policies), True keeps it across the batch (Meta-MAGIC). An inner
    episode's metric is read as the step's increase of the meta-episode's metric sums.
    """
    k_eps = env.config.episodes
    init_carry = batched_initial_carry(policy, env.n_agents, batches)
    # The acting layer's policy actor resets the carry where the meta-episode starts (t == 0);
    # MT policies also start every inner episode afresh.
    actor = acting.policy_actor(policy, params, env, deterministic=deterministic, bound=bound)

    def step(c, k):
        es, carry, acc, finished = c
        if not keep_carry:
            carry = tree_where(es.task.inner.t == 0, init_carry, carry)
        action, carry, _ = actor.act(carry, es, k)
        nxt = jax.vmap(env.step)(es, action)
        ended = (nxt.task.episodes > es.task.episodes) & ~finished
        slot = jax.nn.one_hot(es.task.episodes, k_eps) * ended[:, None]
        acc = {m: a + slot * (nxt.task.sums[m] - es.task.sums[m])[:, None] for m, a in acc.items()}
        return (nxt, carry, acc, finished | nxt.terminated), None

    k_reset, k_run = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, batches))
    acc = {m: jnp.zeros((batches, k_eps)) for m in env.env.metric_names}
    init = (states, init_carry, acc, jnp.zeros(batches, bool))
    (_, _, acc, _), _ = jax.lax.scan(step, init, jax.random.split(k_run, env.max_steps))
    return acc


def summarize(per_episode: np.ndarray) -> dict[str, Any]:
    """[batches, episodes] -> mean (all episodes), se (over batch means), per-episode curve and se."""
    b, k = per_episode.shape
    if b > 1:
        se = float(np.std(per_episode.mean(1), ddof=1)) / math.sqrt(b)
        curve_se = (np.std(per_episode, axis=0, ddof=1) / math.sqrt(b)).tolist()
    else:
        se, curve_se = math.nan, [math.nan] * k
    return {
        "mean": float(per_episode.mean()),
        "se": se,
        "curve": per_episode.mean(0).tolist(),
        "curve_se": curve_se,
    }


def unseen_env(spec: multitask.TaskSpec, loaded: multitask.LoadedMultiTask, episodes: int) -> MetaEnv:
    """The unseen task as batches of `episodes` sequential episodes, checked against the policy."""
    meta = loaded.recipe.meta
    env = MetaEnv(
        spec.build(), MetaConfig(episodes=episodes, meta_state=meta is not None and meta.meta_state)
    )
    trained = [e.env if isinstance(e, MetaEnv) else e for e in loaded.envs]
    multitask.check_unseen(env, loaded.policy.obs_size, trained, spec.label)
    return env


def zero_shot(
    run: str | pathlib.Path, tasks: Sequence[multitask.TaskSpec] = (), *, batches: int = 100, episodes: int = 10,
    seed: int = 0, deterministic: bool = False, out: str | pathlib.Path | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Test a multi-task run on unseen tasks (default: its recipe's `unseen`); writes JSON + PNG to
    `out` (default <run>/zeroshot.json) and returns the result."""
    if batches < 1 or episodes < 1:
        raise ValueError(f"need batches >= 1 and episodes >= 1, got {batches} and {episodes}")
    loaded = multitask.load_multitask_run(run)
    tasks = tuple(tasks) or loaded.recipe.unseen
    if not tasks:
        raise ValueError(f"{run}: its recipe names no unseen tasks; give --task NAME[:key=value,...]")
    envs = [unseen_env(t, loaded, episodes) for t in tasks]  # every check before any compile
    keep = loaded.recipe.meta is not None
    result = {"run": str(run), "method": loaded.recipe.method, "meta": keep, "batches": batches,
              "episodes": episodes, "deterministic": deterministic, "tasks": {}}  # fmt: skip
    for i, (spec, env) in enumerate(zip(tasks, envs, strict=True)):
        per = sequential_episodes(env, loaded.policy, loaded.params, jax.random.key(seed * 1000 + i), batches,
                                  keep_carry=keep, deterministic=deterministic,
                                  bound=acting.recipe_bound(loaded.recipe))  # fmt: skip
        per = jax.device_get(per)
        result["tasks"][spec.label] = {"task": spec.task, "overrides": dict(spec.overrides), "n_agents": env.n_agents,
                                       "metrics": {m: summarize(np.asarray(v)) for m, v in per.items()}}  # fmt: skip
    out = pathlib.Path(out) if out is not None else pathlib.Path(run) / "zeroshot.json"
    ckpt_lib.atomic_write_text(out, ckpt_lib.dumps(result))
    plot(result, out.with_suffix(".png"))
    return result


def plot(result: dict[str, Any], path: pathlib.Path) -> None:
    """Per-episode curves (mean +- SE over batches) of steps taken and success, one panel each."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    FigureCanvasAgg(fig)
    for ax, name in zip(fig.subplots(1, 2), ("steps_taken", "success"), strict=True):
        for label, r in result["tasks"].items():
            if name in r["metrics"]:
                m = r["metrics"][name]
                x = np.arange(1, len(m["curve"]) + 1)
                y, se = np.array(m["curve"]), np.nan_to_num(np.array(m["curve_se"], dtype=float))
                ax.plot(x, y, marker="o", label=label)
                ax.fill_between(x, y - se, y + se, alpha=0.2)
        ax.set_title(
            f"{name.replace('_', ' ')} per episode ({result['method']}{', meta' if result['meta'] else ''})"
        )
        ax.set_xlabel("episode of the batch")
        if ax.lines:
            ax.legend(fontsize="small")
    fileio.save_figure(fig, path, dpi=80)


def format_table(result: dict[str, Any]) -> str:
    lines = [f"{result['method']}{' (meta)' if result['meta'] else ''}: {result['batches']} batches x "
             f"{result['episodes']} episodes"]  # fmt: skip
    for label, r in result["tasks"].items():
        parts = [f"{m} {v['mean']:.3g} +- {v['se']:.2g}" for m, v in r["metrics"].items()]
        lines.append(f"  {label:16} " + ", ".join(parts))
    return "\n".join(lines)
