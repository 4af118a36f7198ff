"""One override mechanism for every frozen config dataclass (tasks, actions, physics, training,
policies): typed values, flat keys routed to the nested config that owns them.

    cfg = config.replace(SoccerConfig(), {"decision_every": 2, "robot_mass": 0.3}, where="soccer-3v2")
    value = config.parse_text("max_steps", "300", int)           # a CLI string, typed by annotation

- A value is checked against the field's annotation (int, float, bool, str, Literal, X | None,
  tuple[...], a nested dataclass): `ConfigError` (a ValueError) names the key, the value and the
  expected type in one line. Lists become tuples by annotation, so configs stay hashable; a float
  with an integral value is accepted for an int field (TOML writes 1e6 as a float); NaN and
  infinities are refused for every number field.
- A flat key that is not a field of the config itself goes to the one nested dataclass field that
  has it (`decision_every` -> `action.decision_every`); dotted keys (`ppo.epochs`) name the path.
  Unknown keys raise, listing the valid ones.
- Configs call `check_fields(self)` in `__post_init__`, so a config built in Python is checked the
  same way as one built from a recipe.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, Union


class ConfigError(ValueError):
    """A config value or key that cannot be used; the message is one line."""


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """name -> resolved annotation of every dataclass field of `cls`."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def describe(annotation: Any) -> str:
    """A short human name of an annotation, for error messages."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is int:
        return "an integer"
    if annotation is float:
        return "a finite number"
    if annotation is bool:
        return "true or false"
    if annotation is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (Union, types.UnionType):
        return " or ".join("none" if a is type(None) else describe(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {describe(args[0]).removeprefix('a ').removeprefix('an ')}s"
        return f"a list of {len(args)} values"
    if dataclasses.is_dataclass(annotation):
        return f"a table of {annotation.__name__} fields"
    return getattr(annotation, "__name__", str(annotation))


def _fail(where: str, key: str, value: Any, annotation: Any) -> ConfigError:
    prefix = f"{where}: " if where else ""
    return ConfigError(f"{prefix}{key} = {value!r}: expected {describe(annotation)}")


def coerce(value: Any, annotation: Any, key: str = "value", where: str = "") -> Any:
    """`value` checked against `annotation` (lists -> tuples); ConfigError if it does not fit."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if annotation is Any or annotation is typing.Any:
        return value
    if annotation is bool:
        if isinstance(value, bool):
            return value
    elif annotation is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)
    elif annotation is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    elif annotation is str:
        if isinstance(value, str):
            return value
    elif origin is Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
    elif origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(value, a, key, where)
            except ConfigError:
                continue
    elif origin is tuple:
        return _coerce_tuple(value, args, annotation, key, where)
    elif dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
        if isinstance(value, annotation):
            return value
        if isinstance(value, Mapping):
            return replace(annotation(), value, where=f"{where}.{key}" if where else key)
    elif isinstance(annotation, type):
        if isinstance(value, annotation):
            return value
    else:
        return value  # an annotation this module does not model: left to the config's own checks
    raise _fail(where, key, value, annotation)


def _coerce_tuple(value, args, annotation, key, where):
    if isinstance(value, Mapping) and len(args) == 2 and args[1] is Ellipsis:
        value = list(value.items())  # {"term": scale} for a tuple of (term, scale) pairs
    if not isinstance(value, (list, tuple)):
        raise _fail(where, key, value, annotation)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(coerce(v, args[0], f"{key}[{i}]", where) for i, v in enumerate(value))
    if args and len(value) != len(args):
        raise _fail(where, key, value, annotation)
    if not args:
        return tuple(value)
    return tuple(coerce(v, a, f"{key}[{i}]", where) for i, (v, a) in enumerate(zip(value, args, strict=True)))


def check_fields(cfg: Any) -> None:
    """For `__post_init__`: check every field of the frozen dataclass `cfg` against its annotation,
    turning lists into tuples in place; ConfigError names the first field that does not fit."""
    where = type(cfg).__name__
    for name, annotation in field_types(type(cfg)).items():
        value = getattr(cfg, name)
        fixed = coerce(value, annotation, name, where)
        if fixed is not value:
            object.__setattr__(cfg, name, fixed)


def _owners(cls: type, key: str) -> list[str]:
    """Names of the nested dataclass fields of `cls` that have a field `key` (one level down)."""
    out = []
    for name, annotation in field_types(cls).items():
        if (
            dataclasses.is_dataclass(annotation)
            and isinstance(annotation, type)
            and key in field_types(annotation)
        ):
            out.append(name)
    return out


def valid_keys(cls: type) -> list[str]:
    """Every key `replace` accepts for `cls`: its fields and those of its nested configs."""
    keys = set(field_types(cls))
    for annotation in field_types(cls).values():
        if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
            keys |= set(field_types(annotation))
    return sorted(keys)


def route(cls: type, overrides: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """Flat and dotted keys -> a nested dict in the shape of `cls` ({"action": {"kind": ...}})."""
    out: dict[str, Any] = {}
    fields = field_types(cls)
    for raw_key, value in overrides.items():
        if not isinstance(raw_key, str):
            raise ConfigError(f"{where}: config keys are strings, got {raw_key!r}")
        key = raw_key.strip().replace("-", "_")
        head, _, rest = key.partition(".")
        if rest:
            if head not in fields or not dataclasses.is_dataclass(fields[head]):
                raise _unknown(cls, key, where)
            out.setdefault(head, {})
            if not isinstance(out[head], dict):
                raise ConfigError(f"{where}: {head} is given both as a whole and by its fields")
            out[head][rest] = value
            continue
        if key in fields:
            if isinstance(value, Mapping) and isinstance(out.get(key), dict):
                out[key].update(value)
            else:
                out[key] = dict(value) if isinstance(value, Mapping) else value
            continue
        owners = _owners(cls, key)
        if not owners:
            raise _unknown(cls, key, where)
        if len(owners) > 1:
            raise ConfigError(f"{where}: {key} is a field of {' and '.join(owners)}; write {owners[0]}.{key}")
        out.setdefault(owners[0], {})
        if not isinstance(out[owners[0]], dict):
            raise ConfigError(f"{where}: {owners[0]} is given both as a whole and by its fields")
        out[owners[0]][key] = value
    return out


def _unknown(cls: type, key: str, where: str) -> ConfigError:
    prefix = f"{where}: " if where else ""
    return ConfigError(f"{prefix}unknown key {key!r}; valid keys: {', '.join(valid_keys(cls))}")


def replace(cfg: Any, overrides: Mapping[str, Any], where: str = "") -> Any:
    """`cfg` with `overrides` (flat, dotted or nested keys) applied and type-checked; the result
    is validated by the config's own `__post_init__`."""
    if not overrides:
        return cfg
    cls = type(cfg)
    fields = field_types(cls)
    changes = {}
    for key, value in route(cls, overrides, where).items():
        annotation = fields[key]
        if isinstance(value, dict) and dataclasses.is_dataclass(annotation):
            changes[key] = replace(getattr(cfg, key), value, where=f"{where}.{key}" if where else key)
        else:
            changes[key] = coerce(value, annotation, key, where)
    try:
        return dataclasses.replace(cfg, **changes)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        prefix = f"{where}: " if where else ""
        raise ConfigError(f"{prefix}{_one_line(e)}") from e


def build(cls: type, values: Mapping[str, Any], where: str = "") -> Any:
    """A `cls` from its defaults and `values` (see `replace`)."""
    return replace(cls(), values, where)


def parse_text(key: str, text: str, annotation: Any = Any, where: str = "") -> Any:
    """A value typed on the command line (`key=text`), parsed as JSON where it parses (numbers,
    true/false, null, lists) and kept as a string where it does not, then checked by `coerce`."""
    stripped = text.strip()
    low = stripped.lower()
    if low in ("none", "null"):
        value: Any = None
    elif low in ("true", "false"):
        value = low == "true"
    else:
        try:
            value = json.loads(stripped)
        except json.JSONDecodeError:
            value = text
    if annotation is str or (typing.get_origin(annotation) is Literal and isinstance(value, (int, float))):
        value = text if not isinstance(value, str) else value
    return coerce(value, annotation, key, where) if annotation is not Any else _freeze(value)


def _freeze(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def parse_pairs(items: typing.Iterable[str], what: str) -> dict[str, str]:
    """["key=value", ...] -> {key: "value"}; ConfigError for an item without "="."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"{what} override {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        key = key.strip().replace("-", "_")
        if not key:
            raise ConfigError(f"{what} override {item!r} has no key")
        out[key] = raw
    return out


def annotation_of(cls: type, key: str) -> Any:
    """The annotation a (flat or dotted) override key of `cls` is checked against; Any if unknown
    (`replace` then reports the unknown key)."""
    key = key.replace("-", "_")
    head, _, rest = key.partition(".")
    fields = field_types(cls)
    if rest:
        sub = fields.get(head)
        return annotation_of(sub, rest) if dataclasses.is_dataclass(sub) else Any
    if key in fields:
        return fields[key]
    owners = _owners(cls, key)
    return field_types(fields[owners[0]])[key] if len(owners) == 1 else Any


def parse_overrides(cls: type, items: typing.Iterable[str], what: str) -> dict[str, Any]:
    """CLI `key=value` strings -> typed values for `replace(cls(...), ...)`."""
    where = f"{what} override"
    return {
        k: parse_text(k, raw, annotation_of(cls, k), where) for k, raw in parse_pairs(items, what).items()
    }


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as plain nested dicts and lists (JSON-ready)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))
