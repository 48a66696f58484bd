"""The config builder every package uses: YAML mappings to frozen dataclasses, checked key by key.

``build(cls, raw, where)`` refuses unknown and missing keys and values of the wrong type, and every
error names ``where`` and the key. A ``Union`` of dataclasses that each declare ``TYPE`` is chosen by
the mapping's ``type`` key.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Gains:
...     kp: float = 1.0
>>> build(Gains, {"kp": 2}, "gains").kp
2.0
>>> build(Gains, {"kd": 2}, "gains")
Traceback (most recent call last):
...
microtac_farm.common.errors.ConfigError: gains: unknown key(s) ['kd']; known keys are ['kp']
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import typing
from pathlib import Path
from typing import Any, Union

import yaml

from microtac_farm.common.errors import ConfigError


def read_yaml_mapping(path: Union[str, os.PathLike], what: str, empty_ok: bool = False) -> dict:
    """A YAML file's top-level mapping; ``ConfigError`` naming ``what``, the file and the line."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot read it ({exc.strerror})") from exc
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{what} {path}: malformed YAML{where}: {problem}") from exc
    if raw is None and empty_ok:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{what} {path}: expected a mapping at the top, got {type(raw).__name__}")
    return raw


def merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``, mappings key by key (config overrides)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def build(cls: type, raw: Any, where: str) -> Any:
    """Build dataclass ``cls`` from a plain mapping, checking keys and types; errors name the key."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(raw).__name__} ({raw!r})")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - known)
    if unknown:
        hints = "".join(f"; did you mean '{close}' for '{key}'?" for key in unknown
                        for close in difflib.get_close_matches(key, sorted(known), n=1))
        raise ConfigError(f"{where}: unknown key(s) {unknown}{hints}; known keys are {sorted(known)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in raw:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{where}: missing required key '{f.name}'")
            continue
        kwargs[f.name] = _coerce(hints[f.name], raw[f.name], f"{where}: key '{f.name}'")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _coerce(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is Union:
        if value is None and type(None) in args:
            return None
        tagged = {a.TYPE: a for a in args if dataclasses.is_dataclass(a) and hasattr(a, "TYPE")}
        if tagged:
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__} ({value!r})")
            kind = value.get("type")
            if kind not in tagged:
                raise ConfigError(f"{where}: key 'type' is {kind!r}, not one of {sorted(tagged)}")
            return build(tagged[kind], value, f"{where} ({kind})")
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{where}: {value!r} fits none of {args}")
    if dataclasses.is_dataclass(hint):
        return build(hint, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def to_plain(value: Any) -> Any:
    """Tuples to lists, recursively: a config as YAML and the wire write it."""
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    return value
