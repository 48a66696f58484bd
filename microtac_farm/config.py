"""Typed configuration of a sensor node, read from YAML and validated with messages that name the key.

Example::

    from microtac_farm.config import load_sensor_config
    cfg = load_sensor_config("configs/sensors/index.yaml")
    cfg.finger, cfg.node.port, cfg.processing.size

Relative paths in a config file are resolved against the folder that holds that file, so a config
works from any working directory.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import yaml

from microtac_farm import FINGERS
from microtac_farm.errors import ConfigError


@dataclass(frozen=True)
class ProcessingConfig:
    """Parameters of the per-frame image pipeline (see ``microtac_farm.processing.pipeline``)."""

    gray: bool = True
    bbox: Optional[tuple[int, int, int, int]] = None  # crop box [x0, y0, x1, y1] in source pixels
    size: tuple[int, int] = (240, 135)  # output (width, height) in pixels
    interpolation: str = "bilinear"  # bilinear | area | nearest | bicubic
    threshold: Optional[tuple[int, int]] = None  # adaptive threshold [block_size, C]
    circle_mask_radius: Optional[float] = None  # in cropped-image pixels, centred

    def __post_init__(self) -> None:
        if self.bbox is not None:
            x0, y0, x1, y1 = self.bbox
            if x1 <= x0 or y1 <= y0 or min(self.bbox) < 0:
                raise ValueError(f"bbox {list(self.bbox)} must be [x0, y0, x1, y1] with x1>x0>=0, y1>y0>=0")
        if self.size[0] <= 0 or self.size[1] <= 0:
            raise ValueError(f"size {list(self.size)} must be positive [width, height]")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation {self.interpolation!r} is not one of {sorted(INTERPOLATIONS)}")
        if self.threshold is not None:
            block, _c = self.threshold
            if block < 3 or block % 2 == 0:
                raise ValueError(f"threshold block size {block} must be odd and >= 3")
            if not self.gray:
                raise ValueError("threshold needs gray: true")
        if self.circle_mask_radius is not None and self.circle_mask_radius <= 0:
            raise ValueError("circle_mask_radius must be positive")


INTERPOLATIONS = ("bilinear", "area", "nearest", "bicubic")


@dataclass(frozen=True)
class SourceConfig:
    """Where frames come from. ``type`` selects the backend; unused keys must stay unset."""

    type: str  # camera | replay | simulated
    # camera
    device: Union[int, str, None] = None  # index, /dev/v4l/by-id/... path, or a video file
    width: int = 1280
    height: int = 720
    fps: Optional[float] = None
    stale_after_s: float = 0.5  # no new frame for this long -> the camera counts as dropped
    frozen_after_s: float = 1.0  # identical frames for this long -> frozen
    # replay
    path: Optional[str] = None
    rate_hz: Optional[float] = None  # None: the recorded timestamps (time_s column)
    loop: bool = True
    start: int = 0
    preload: Optional[bool] = None  # decode every frame at start; null: when they fit 256 MB decoded
    # simulated
    renderer: Optional[str] = None  # "package.module:factory"
    renderer_args: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.type not in ("camera", "replay", "simulated"):
            raise ValueError(f"type {self.type!r} is not one of camera, replay, simulated")
        if self.type == "camera" and self.device is None:
            raise ValueError("a camera source needs device (an index or a /dev/v4l/by-id/... path)")
        if self.type == "replay" and not self.path:
            raise ValueError("a replay source needs path (a folder with processed_images/ and a CSV)")
        if self.type == "simulated" and not self.renderer:
            raise ValueError("a simulated source needs renderer ('package.module:factory')")
        if self.rate_hz is not None and self.rate_hz <= 0:
            raise ValueError("rate_hz must be positive")


@dataclass(frozen=True)
class ModelConfig:
    weights: str  # path of the weights file
    runtime: str = "torch"
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        if self.runtime not in ("torch", "onnx"):
            raise ValueError(f"runtime {self.runtime!r} is not one of: torch, onnx")


@dataclass(frozen=True)
class NameServerConfig:
    host: str = "127.0.0.1"
    port: int = 9090


@dataclass(frozen=True)
class NodeConfig:
    """How the node is served: a fixed address and object id, so its URI survives restarts."""

    host: str = "127.0.0.1"
    port: int = 9101
    object_id: Optional[str] = None  # default microtac.sensor.<finger>
    name_server: NameServerConfig = field(default_factory=NameServerConfig)
    register_retry_s: float = 0.5
    nat_host: Optional[str] = None
    nat_port: Optional[int] = None
    tls_dir: Optional[str] = None  # a `farm certs` folder: mutual TLS as this finger (docs/security.md)

    def __post_init__(self) -> None:
        if self.host in ("0.0.0.0", "::", ""):
            raise ValueError("host must be an address clients can reach, never 0.0.0.0 (Pyro5 URIs)")
        if not 0 < self.port < 65536:
            raise ValueError(f"port {self.port} is not in 1..65535")


@dataclass(frozen=True)
class SensorConfig:
    finger: str
    source: SourceConfig
    processing: ProcessingConfig = field(default_factory=ProcessingConfig)
    reference: Optional[str] = None  # no-contact reference frame (an image file)
    model: Optional[ModelConfig] = None  # None: capture, process and SSIM only; no forces
    node: NodeConfig = field(default_factory=NodeConfig)
    description: str = ""
    config_path: Optional[str] = None  # where it was read from (set by the loader)

    def __post_init__(self) -> None:
        if self.finger not in FINGERS:
            raise ValueError(f"finger {self.finger!r} is not one of {list(FINGERS)}")

    @property
    def object_id(self) -> str:
        return self.node.object_id or f"microtac.sensor.{self.finger}"

    def to_dict(self) -> dict:
        return _to_plain(dataclasses.asdict(self))


def _to_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    return value


# -- loading -----------------------------------------------------------------------------------

#: the keys that hold paths; a file's relative ones resolve against that file's folder
PATH_KEYS = {("source", "path"), ("reference",), ("model", "weights"), ("node", "tls_dir")}


def load_sensor_config(path: Union[str, os.PathLike], overrides: Optional[dict] = None) -> SensorConfig:
    """Read, resolve and validate a sensor node's YAML config.

    ``overrides`` is a nested dict merged over the file (used by the embedded default to change
    ports or the replay offset); its paths are taken as given (absolute or relative to the cwd).
    """
    path = Path(path)
    raw = read_yaml_mapping(path, "sensor config")
    _resolve_paths(raw, path.parent)
    where = f"sensor config {path}"
    if overrides:
        try:
            return build(SensorConfig, {**merge(raw, overrides), "config_path": str(path)},
                         f"{where} with its overrides")
        except ConfigError:
            pass  # the file's own error, if it has one, is the one to tell; else the overrides'
    try:
        config = build(SensorConfig, {**raw, "config_path": str(path)}, where)
    except ConfigError as exc:
        raise ConfigError(_with_line(str(exc), path)) from exc
    if overrides:  # the file alone is good: the overrides are what is wrong
        return build(SensorConfig, {**merge(raw, overrides), "config_path": str(path)},
                     f"{where} with its overrides")
    return config


def check_override_key(cls: type, dotted: str) -> None:
    """``ConfigError`` unless ``dotted`` (``source.rate_hz``) names a field of ``cls``, nested through
    its dataclass fields; the message suggests the closest known key."""
    holder, parts = cls, dotted.split(".")
    for depth, part in enumerate(parts):
        if not dataclasses.is_dataclass(holder):
            return  # below a plain mapping (renderer_args): the component checks its own keys
        fields = {f.name: f for f in dataclasses.fields(holder)}
        if part not in fields:
            at = ".".join(parts[:depth]) or "the top level"
            close = difflib.get_close_matches(part, sorted(fields), n=1)
            hint = f"; did you mean '{'.'.join([*parts[:depth], close[0]])}'?" if close else ""
            raise ConfigError(f"unknown key '{part}' in {at}{hint} (known: {', '.join(sorted(fields))})")
        hint_type = typing.get_type_hints(holder)[part]
        args = [a for a in typing.get_args(hint_type) if a is not type(None)]
        holder = args[0] if args and dataclasses.is_dataclass(args[0]) else hint_type


def _with_line(message: str, path: Path) -> str:
    """The message with the line of the first unknown key it names in ``path``, where found."""
    import re

    found = re.search(r"unknown key\(s\) \['([^']+)'", message)
    if not found:
        return message
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return message
    for number, line in enumerate(lines, 1):
        if re.match(rf"\s*{re.escape(found.group(1))}\s*:", line):
            return message.replace(f"{path}:", f"{path}, line {number}:", 1)
    return message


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


def _resolve_paths(raw: dict, base: Path) -> None:
    for keys in PATH_KEYS:
        holder = raw
        for key in keys[:-1]:
            holder = holder.get(key) if isinstance(holder, dict) else None
        if isinstance(holder, dict) and isinstance(holder.get(keys[-1]), str):
            value = os.path.expandvars(os.path.expanduser(holder[keys[-1]]))
            if not os.path.isabs(value):
                value = os.path.normpath(str(base / value))
            holder[keys[-1]] = value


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
        raise ConfigError(f"{where}: unknown key(s) {unknown}{hints} (known keys are {sorted(known)})")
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
