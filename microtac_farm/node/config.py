"""Typed configuration of a sensor node, read from YAML and validated with messages that name the key.

Example::

    from microtac_farm.node.config import load_sensor_config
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
from typing import ClassVar, Optional, Union

from microtac_farm import FINGERS
from microtac_farm.common.config import build, merge, read_yaml_mapping, to_plain
from microtac_farm.common.errors import ConfigError


@dataclass(frozen=True)
class ProcessingConfig:
    """Parameters of the per-frame image pipeline (see ``microtac_farm.node.processing.pipeline``)."""

    gray: bool = True
    bbox: Optional[tuple[int, int, int, int]] = None  # crop box [x0, y0, x1, y1] in source pixels
    size: tuple[int, int] = (240, 135)  # output (width, height) in pixels
    interpolation: str = "bilinear"  # bilinear | area | nearest | bicubic
    threshold: Optional[tuple[int, int]] = None  # adaptive threshold [block_size, C]
    circle_mask_radius: Optional[float] = None  # in cropped-image pixels, centred
    # the frames' (width, height); a frame of another size is counted and refused (None: the first
    # frame's size is every frame's), or resized with the others when resize_other_sizes is true
    input_size: Optional[tuple[int, int]] = None
    resize_other_sizes: bool = False

    def __post_init__(self) -> None:
        if self.input_size is not None and (len(self.input_size) != 2 or min(self.input_size) <= 0):
            raise ValueError(f"input_size {list(self.input_size)} must be a positive [width, height]")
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


def _check_type(cfg, type_: str) -> None:
    if cfg.type != type_:
        raise ValueError(f"type {cfg.type!r} given to the {type_} source's config")


@dataclass(frozen=True)
class CameraSourceConfig:
    """A USB camera read by OpenCV (``microtac_farm.node.sources.camera``)."""

    TYPE: ClassVar[str] = "camera"
    device: Union[int, str]  # index, /dev/v4l/by-id/... path, or a video file
    type: str = "camera"
    width: int = 1280
    height: int = 720
    fps: Optional[float] = None
    stale_after_s: float = 0.5  # no new frame for this long: the camera counts as dropped
    frozen_after_s: float = 1.0  # identical frames for this long: frozen

    def __post_init__(self) -> None:
        _check_type(self, self.TYPE)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"width and height must be positive, got {self.width}x{self.height}")
        if self.fps is not None and self.fps <= 0:
            raise ValueError("fps must be positive")


@dataclass(frozen=True)
class ReplaySourceConfig:
    """A recording in the lab layout, replayed in time order (``microtac_farm.node.sources.replay``)."""

    TYPE: ClassVar[str] = "replay"
    path: str  # a folder with processed_images/ and targets.csv
    type: str = "replay"
    rate_hz: Optional[float] = None  # None: the recorded timestamps (time_s column)
    loop: bool = True
    start: int = 0
    preload: Optional[bool] = None  # decode every frame at start; null: when they fit 256 MB decoded

    def __post_init__(self) -> None:
        _check_type(self, self.TYPE)
        if not self.path:
            raise ValueError("path must name a folder with processed_images/ and a CSV")
        if self.rate_hz is not None and self.rate_hz <= 0:
            raise ValueError("rate_hz must be positive")


@dataclass(frozen=True)
class WorldContactConfig:
    """Where the world service is: found through the name server, or at ``uri``."""

    ns_host: str = "127.0.0.1"
    ns_port: int = 9090
    uri: Optional[str] = None
    timeout_s: float = 1.0


@dataclass(frozen=True)
class ScriptContactConfig:
    """A repeating contact script (``microtac_farm.sim.twin.live.ScriptedContact``)."""

    script: str = "tap_shear"  # tap_shear | tap_shear_line | tap | none
    period_s: float = 4.0
    depth_mm: float = 2.0
    shear_mm: float = 1.0
    alpha_deg: float = 0.0
    beta_deg: float = 0.0
    phase_s: float = 0.0


@dataclass(frozen=True)
class SimulatedSourceConfig:
    """The microTac twin rendering live (``microtac_farm.node.sources.simulated``): the contact
    comes from the world service (``world``) or from a script (``script``), exactly one."""

    TYPE: ClassVar[str] = "simulated"
    type: str = "simulated"
    rate_hz: float = 60.0
    world: Optional[WorldContactConfig] = None
    script: Optional[ScriptContactConfig] = None
    seed: int = 0  # the twin's manufacturing variation
    noise: bool = True  # the camera's noise on every frame

    def __post_init__(self) -> None:
        _check_type(self, self.TYPE)
        if not self.rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if (self.world is None) == (self.script is None):
            raise ValueError("a simulated source takes its contact from exactly one of world"
                             " ({ns_host, ns_port}) and script ({script: tap_shear, ...})")


SourceConfig = Union[CameraSourceConfig, ReplaySourceConfig, SimulatedSourceConfig]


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
    # OpenCV's threads for the node's image work (render, process, SSIM; process-wide). 1: each call
    # runs in its caller's thread. More splits a call over a pool whose idle workers spin between
    # frames: on two cores that cost 1 ms of CPU a frame and saved none. 0: OpenCV's own default.
    opencv_threads: int = 1

    def __post_init__(self) -> None:
        if not 0 <= self.opencv_threads <= 64:
            raise ValueError(f"opencv_threads must be in 0-64 (0: OpenCV's default), got"
                             f" {self.opencv_threads}")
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
        return to_plain(dataclasses.asdict(self))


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
    its dataclass fields (any of a union's); the message suggests the closest known key."""
    holders, parts = [cls], dotted.split(".")
    for depth, part in enumerate(parts):
        holders = [h for h in holders if dataclasses.is_dataclass(h)]
        if not holders:
            return  # below a plain mapping (renderer_args): the component checks its own keys
        fields = sorted({f.name for h in holders for f in dataclasses.fields(h)})
        owners = [h for h in holders if part in {f.name for f in dataclasses.fields(h)}]
        if not owners:
            at = ".".join(parts[:depth]) or "the top level"
            close = difflib.get_close_matches(part, fields, n=1)
            hint = f"; did you mean '{'.'.join([*parts[:depth], close[0]])}'?" if close else ""
            raise ConfigError(f"unknown key '{part}' in {at}{hint} (known: {', '.join(fields)})")
        nxt = []
        for h in owners:
            hint_type = typing.get_type_hints(h)[part]
            args = [x for x in typing.get_args(hint_type) if x is not type(None)]
            nxt += args if args else [hint_type]
        holders = nxt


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
