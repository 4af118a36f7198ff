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
`decision_every`, ...), of its `PhysicalParams` (`robot_mass`, ...) or of its
`DomainRandomization` (`dr_mass`, `message_dropout`, ...), each checked against its annotation
(`magic_mj.config`). Unknown names raise a ValueError that lists the valid ones; team-size
overrides rename the task (`soccer-3v2` with `n_attackers=4` is `soccer-4v2`).
"""

from __future__ import annotations

import re
from collections.abc import Callable

from magic_mj import config as config_lib
from magic_mj.tasks import pursuit, soccer
from magic_mj.tasks.base import Env

SOCCER_PRESETS = ("soccer-3v2", "soccer-2v2", "soccer-3v3", "soccer-2v3", "soccer-4v3")
DEFAULT_TASK = "soccer-3v2"
MAX_SOCCER = (8, 6)
PURSUIT_RANGE = (2, 16)


def _apply_overrides(cfg, overrides: dict, name: str):
    """`cfg` with `overrides` routed to it or its nested action / params / randomize configs and
    type-checked (`magic_mj.config.replace`); unknown keys list the valid overrides."""
    unknown = [k for k in overrides if k not in config_lib.valid_keys(type(cfg))]
    if unknown:
        valid = ", ".join(config_lib.valid_keys(type(cfg)))
        raise ValueError(f"{name}: unknown override {unknown[0]!r}; valid overrides: {valid}")
    return config_lib.replace(cfg, overrides, where=name)


def _team_name(name: str, family: str, sizes: dict, overrides: dict) -> str:
    """The task name that states the team sizes actually run: `soccer-3v2` with n_attackers=4
    is `soccer-4v2`, `pursuit-5` with n_predators=6 is `pursuit-6`."""
    values = {k: overrides.get(k, v) for k, v in sizes.items()}
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{name}: {k} = {v!r}: expected an integer")
    return family.format(**values)


def _soccer(n_att: int, n_def: int, name: str, overrides: dict) -> Env:
    name = _team_name(
        name, "soccer-{n_attackers}v{n_defenders}", {"n_attackers": n_att, "n_defenders": n_def}, overrides
    )
    n_att = overrides.pop("n_attackers", n_att)
    n_def = overrides.pop("n_defenders", n_def)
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
    family = "pursuit-evade-{n_predators}" if evade else "pursuit-{n_predators}"
    name = _team_name(name, family, {"n_predators": n}, overrides)
    n = overrides.pop("n_predators", n)
    lo, hi = PURSUIT_RANGE
    if not lo <= n <= hi:
        raise ValueError(f"{name}: pursuit takes {lo} to {hi} predators, got {n}")
    if "evade" in overrides and overrides.pop("evade") is not evade:
        raise ValueError(f"{name}: evade is set by the name (pursuit-N or pursuit-evade-N)")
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
    """Build the task `name` (see the module docstring) with config `overrides`.

    The built env's `name` always states the team sizes it runs: team-size overrides rename it
    (`make("soccer-3v2", n_attackers=4).name == "soccer-4v2"`)."""
    if not isinstance(name, str):
        raise ValueError(f"task name must be a string, got {name!r}")
    for pattern, build in _PATTERNS:
        m = re.fullmatch(pattern, name)
        if m:
            return build(m, name, dict(overrides))
    raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(EXAMPLES)}")
