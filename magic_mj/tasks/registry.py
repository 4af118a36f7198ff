"""Task names -> constructors, presets and keyword overrides.

Names:
- `soccer-3v2` (the default), `soccer-2v2`, `soccer-3v3`, `soccer-2v3`, `soccer-4v3`, and any
  `soccer-NvM` (1 <= N <= 8 attackers, 0 <= M <= 6 defenders);
- `pursuit-N` (stationary prey, 2 <= N <= 16; `pursuit-5` and `pursuit-10` match the thesis's
  10x10 and 20x20 grid levels), `pursuit-evade-N` (scripted fleeing prey);
- `grid-pp-easy|medium|hard` (the IC3Net predator-prey grid), `grid-tj-easy|medium|hard` (the
  IC3Net traffic junction), `toy-comm`, `toy-continuous` (physics-free test tasks).

`make(name, **overrides)` replaces fields of the task's config: a field of the task config itself
(e.g. `max_steps`, `fidelity`, `defender_speed`), of its `ActionConfig` (`kind`,
`decision_every`, ...), or of its `PhysicalParams` (`robot_mass`, ...). Unknown names raise a
ValueError that lists the valid ones.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable

from magic_mj import actions, randomize, robot
from magic_mj.tasks import pursuit, soccer
from magic_mj.tasks.base import Env

SOCCER_PRESETS = ("soccer-3v2", "soccer-2v2", "soccer-3v3", "soccer-2v3", "soccer-4v3")
DEFAULT_TASK = "soccer-3v2"
MAX_SOCCER = (8, 6)
PURSUIT_RANGE = (2, 16)


def _apply_overrides(cfg, overrides: dict, name: str):
    """dataclasses.replace over the config and its nested action / params configs."""
    top = {f.name for f in dataclasses.fields(cfg)}
    act = {f.name for f in dataclasses.fields(actions.ActionConfig)}
    phys = {f.name for f in dataclasses.fields(robot.PhysicalParams)}
    rand = {f.name for f in dataclasses.fields(randomize.DomainRandomization)}
    direct, a_over, p_over, r_over = {}, {}, {}, {}
    for key, value in overrides.items():
        if key in top:
            direct[key] = value
        elif key in act:
            a_over[key] = value
        elif key in phys:
            p_over[key] = value
        elif key in rand and hasattr(cfg, "randomize"):
            r_over[key] = value
        else:
            valid = sorted(top | act | phys | (rand if hasattr(cfg, "randomize") else set()))
            raise ValueError(f"{name}: unknown override {key!r}; valid overrides: {', '.join(valid)}")
    if "shaping" in direct and isinstance(direct["shaping"], dict):
        direct["shaping"] = tuple(direct["shaping"].items())
    for key in ("attacker_x", "attacker_y", "defender_x", "defender_y", "keeper_y"):
        if key in direct:
            direct[key] = tuple(direct[key])
    if "primitives" in a_over:
        a_over["primitives"] = tuple(a_over["primitives"])
    base_action = direct.pop("action", cfg.action)
    base_params = direct.pop("params", cfg.params)
    base_rand = direct.pop("randomize", cfg.randomize)
    cfg = dataclasses.replace(
        cfg,
        action=dataclasses.replace(base_action, **a_over),
        params=dataclasses.replace(base_params, **p_over),
        randomize=dataclasses.replace(base_rand, **r_over),
        **direct,
    )
    return cfg


def _soccer(n_att: int, n_def: int, name: str, overrides: dict) -> Env:
    if not (1 <= n_att <= MAX_SOCCER[0] and 0 <= n_def <= MAX_SOCCER[1]):
        raise ValueError(
            f"{name}: team sizes out of range: soccer-NvM takes 1 <= N <= {MAX_SOCCER[0]} attackers and "
            f"0 <= M <= {MAX_SOCCER[1]} defenders"
        )
    cfg = soccer.SoccerConfig(
        n_attackers=n_att, n_defenders=n_def, max_attackers=max(4, n_att), max_defenders=max(3, n_def)
    )
    return soccer.Soccer(_apply_overrides(cfg, overrides, name), name=name)


def _pursuit(n: int, evade: bool, name: str, overrides: dict) -> Env:
    lo, hi = PURSUIT_RANGE
    if not lo <= n <= hi:
        raise ValueError(f"{name}: pursuit takes {lo} to {hi} predators, got {n}")
    cfg = pursuit.preset(n, evade=evade)
    return pursuit.Pursuit(_apply_overrides(cfg, overrides, name), name=name)


def _external(module: str) -> Callable[[str, dict], Env]:
    def build(name: str, overrides: dict) -> Env:
        mod = __import__(f"magic_mj.tasks.{module}", fromlist=["make_env"])
        return mod.make_env(name, **overrides)

    return build


_PATTERNS: tuple[tuple[str, Callable[[re.Match, str, dict], Env]], ...] = (
    (r"soccer-(\d+)v(\d+)", lambda m, n, o: _soccer(int(m[1]), int(m[2]), n, o)),
    (r"pursuit-(\d+)", lambda m, n, o: _pursuit(int(m[1]), False, n, o)),
    (r"pursuit-evade-(\d+)", lambda m, n, o: _pursuit(int(m[1]), True, n, o)),
    (r"grid-pp-(easy|medium|hard)", lambda m, n, o: _external("grid_pp")(n, o)),
    (r"grid-tj-(easy|medium|hard)", lambda m, n, o: _external("grid_tj")(n, o)),
    (r"toy-(comm|continuous)", lambda m, n, o: _external("toy")(n, o)),
)

EXAMPLES = (
    *SOCCER_PRESETS,
    "soccer-NvM",
    "pursuit-5",
    "pursuit-10",
    "pursuit-N",
    "pursuit-evade-N",
    "grid-pp-easy",
    "grid-pp-medium",
    "grid-pp-hard",
    "grid-tj-easy",
    "grid-tj-medium",
    "grid-tj-hard",
    "toy-comm",
    "toy-continuous",
)


def make(name: str = DEFAULT_TASK, **overrides) -> Env:
    """Build the task `name` (see the module docstring) with config `overrides`."""
    if not isinstance(name, str):
        raise ValueError(f"task name must be a string, got {name!r}")
    for pattern, build in _PATTERNS:
        m = re.fullmatch(pattern, name)
        if m:
            return build(m, name, overrides)
    raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(EXAMPLES)}")
