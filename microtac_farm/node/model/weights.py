"""The weights file: one ``.pt`` holding the state dict and everything needed to use it.

Layout (``torch.save`` of a plain dict, read back with ``torch.load(..., weights_only=True)``)::

    {"format": "microtac-farm/weights", "format_version": 1,
     "metadata": {"architecture": {...}, "image": {...}, "labels": [...], "finger": ...,
                  "sensor": ..., "created": ..., "training": {...}},
     "state_dict": {"features.block1.conv.weight": tensor, ...}}

``save_weights`` also writes ``<path>.json`` next to it (the metadata, for people; the loader
reads only the ``.pt``). Every failure raises ``WeightsError`` naming the file.

Example::

    from microtac_farm.node.model.weights import load_weights, make_untrained_weights
    path = make_untrained_weights("/tmp/index.pt", finger="index", seed=0)
    meta, state = load_weights(path)
    meta.architecture.conv_filters, [s.name for s in meta.labels]  # (32, 32, 32, 32), ['z', ...]
    meta.processing()  # ProcessingConfig(gray=True, bbox=None, size=(240, 135), ...)
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import hashlib
import json
import os
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

from microtac_farm import FINGERS
from microtac_farm.common.errors import WeightsError
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.architecture import CNNArchitecture, parameter_count
from microtac_farm.node.model.labels import MICROTAC_LABELS, LabelSpec, output_keys

if TYPE_CHECKING:  # torch is imported by the functions that read or write tensors
    import torch

    from microtac_farm.node.model.cnn import PoseForceCNN

FORMAT = "microtac-farm/weights"
FORMAT_VERSION = 1

PathLike = Union[str, "os.PathLike[str]"]


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _image_dict(image: ProcessingConfig | Mapping[str, Any]) -> dict[str, Any]:
    """Validated ``dataclasses.asdict`` of a ``ProcessingConfig`` (lists become tuples)."""
    if isinstance(image, ProcessingConfig):
        return dataclasses.asdict(image)
    if not isinstance(image, Mapping):
        raise ValueError(
            f"image must be a ProcessingConfig or a mapping, got {type(image).__name__}"
        )
    known = {f.name for f in dataclasses.fields(ProcessingConfig)}
    unknown = sorted(set(image) - known)
    if unknown:
        raise ValueError(f"image: unknown key(s) {unknown}; known keys are {sorted(known)}")
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in image.items()}
    return dataclasses.asdict(ProcessingConfig(**kwargs))


@dataclass(frozen=True)
class WeightsMetadata:
    """What a weights file says about itself.

    ``image`` is the processing the training images went through (the fields of
    ``ProcessingConfig``; a ``ProcessingConfig`` is accepted too); ``finger`` is None for a model
    trained on several fingers; ``sensor`` is free text ("microtac-index", "tactip_real/cr_tactip");
    ``training`` is free, JSON-ready data (epochs, losses, data set names).

    >>> from microtac_farm.node.model.labels import MICROTAC_LABELS
    >>> m = WeightsMetadata(CNNArchitecture(), ProcessingConfig(), MICROTAC_LABELS, finger="index")
    >>> WeightsMetadata.from_dict(m.to_dict()) == m
    True
    """

    architecture: CNNArchitecture
    image: dict[str, Any]
    labels: tuple[LabelSpec, ...]
    finger: str | None = None
    sensor: str = ""
    created: str = field(default_factory=_now)
    training: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.architecture, CNNArchitecture):
            raise ValueError(f"architecture must be a CNNArchitecture, got {self.architecture!r}")
        object.__setattr__(self, "image", _image_dict(self.image))
        if isinstance(self.labels, (str, bytes)) or not isinstance(self.labels, Sequence):
            raise ValueError(f"labels must be a list of LabelSpec, got {self.labels!r}")
        labels = tuple(self.labels)
        if not all(isinstance(s, LabelSpec) for s in labels):
            raise ValueError(f"labels must be LabelSpec objects, got {labels!r}")
        output_keys(labels)  # distinct keys
        object.__setattr__(self, "labels", labels)
        if self.architecture.n_outputs != len(labels):
            raise ValueError(
                f"the architecture has {self.architecture.n_outputs} outputs but there are "
                f"{len(labels)} labels; they must match"
            )
        width, height = self.image["size"]
        if tuple(self.architecture.input_shape) != (height, width):
            raise ValueError(
                f"architecture input_shape {list(self.architecture.input_shape)} (height, width) "
                f"does not match image size {[width, height]} (width, height)"
            )
        if self.finger is not None and self.finger not in FINGERS:
            raise ValueError(f"finger {self.finger!r} is not one of {list(FINGERS)} (or None)")
        if not isinstance(self.sensor, str) or not isinstance(self.created, str):
            raise ValueError("sensor and created must be strings")
        if not isinstance(self.training, dict):
            raise ValueError(f"training must be a mapping, got {type(self.training).__name__}")

    def processing(self) -> ProcessingConfig:
        """The training images' processing as a ``ProcessingConfig``."""
        return ProcessingConfig(**self.image)

    def processing_differences(self, cfg: ProcessingConfig) -> dict[str, tuple[Any, Any]]:
        """Fields where ``cfg`` differs from the training processing: ``{field: (trained, cfg)}``.

        A sensor node can refuse (or warn about) a model trained on differently processed images.
        """
        given = dataclasses.asdict(cfg)
        return {k: (v, given[k]) for k, v in self.image.items() if given.get(k) != v}

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (lists, not tuples)."""
        return {
            "architecture": self.architecture.to_dict(),
            "image": _plain(self.image),
            "labels": [s.to_dict() for s in self.labels],
            "finger": self.finger,
            "sensor": self.sensor,
            "created": self.created,
            "training": _plain(self.training),
        }

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any]) -> WeightsMetadata:
        """Inverse of ``to_dict``; raises ValueError on unknown or missing keys."""
        if not isinstance(raw, Mapping):
            raise ValueError(f"metadata must be a mapping, got {type(raw).__name__}")
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(raw) - set(known))
        if unknown:
            raise ValueError(f"metadata: unknown key(s) {unknown}; known keys are {known}")
        missing = [k for k in ("architecture", "image", "labels") if k not in raw]
        if missing:
            raise ValueError(f"metadata: missing key(s) {missing}")
        if not isinstance(raw["labels"], (list, tuple)):
            raise ValueError(f"metadata: labels must be a list, got {type(raw['labels']).__name__}")
        kwargs = dict(raw)
        kwargs["architecture"] = CNNArchitecture.from_dict(raw["architecture"])
        kwargs["labels"] = tuple(LabelSpec.from_dict(s) for s in raw["labels"])
        return cls(**kwargs)


# -- state dict checks ----------------------------------------------------------------------------


def expected_state_shapes(arch: CNNArchitecture) -> dict[str, tuple[int, ...]]:
    """Key -> shape of ``PoseForceCNN(arch).state_dict()`` (built on the meta device: no memory).

    >>> expected_state_shapes(CNNArchitecture())["head.dense1.weight"]
    (512, 2496)
    """
    return dict(_expected_state_shapes(arch))


@functools.lru_cache(maxsize=16)
def _expected_state_shapes(arch: CNNArchitecture) -> tuple[tuple[str, tuple[int, ...]], ...]:
    import torch

    from microtac_farm.node.model.cnn import PoseForceCNN

    with torch.device("meta"):
        net = PoseForceCNN(arch)
    return tuple((k, tuple(v.shape)) for k, v in net.state_dict().items())


def state_dict_mismatch(state_dict: Mapping[str, Any], arch: CNNArchitecture) -> str | None:
    """None if ``state_dict`` fits ``arch``, else a sentence naming the first mismatching key."""
    import torch

    expected = expected_state_shapes(arch)
    problems = []
    for key, shape in expected.items():
        if key not in state_dict:
            problems.append(f"key '{key}' (shape {list(shape)}) is missing")
        elif not isinstance(state_dict[key], torch.Tensor):
            problems.append(f"key '{key}' holds a {type(state_dict[key]).__name__}, not a tensor")
        elif tuple(state_dict[key].shape) != shape:
            problems.append(
                f"key '{key}' has shape {list(state_dict[key].shape)} but the architecture needs "
                f"{list(shape)}"
            )
    problems += [f"key '{k}' is not in the architecture" for k in state_dict if k not in expected]
    if not problems:
        return None
    text = problems[0] + (f" ({len(problems) - 1} more mismatch(es))" if len(problems) > 1 else "")
    if state_dict and all(str(k).startswith("module.") for k in state_dict):
        text += ("; the keys start with 'module.' (a DataParallel model): "
                 "save model.module.state_dict()")
    return text


def _non_finite_key(state_dict: Mapping[str, torch.Tensor]) -> str | None:
    import torch

    for key, value in state_dict.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            return key
    return None


# -- save / load ----------------------------------------------------------------------------------


def save_weights(path: PathLike, model_state_dict: Mapping[str, torch.Tensor],
                 metadata: WeightsMetadata) -> Path:
    """Write ``path`` (the ``.pt``) and ``<path>.json`` (its metadata, for people); return ``path``.

    The state dict is checked against ``metadata.architecture`` first, and the file is written to
    a temporary name and renamed, so a crash never leaves a half-written weights file.
    """
    import torch

    path = Path(path)
    if not isinstance(metadata, WeightsMetadata):
        raise WeightsError(
            f"weights file {path}: metadata must be a WeightsMetadata, got {metadata!r}"
        )
    problem = state_dict_mismatch(model_state_dict, metadata.architecture)
    if problem:
        raise WeightsError(f"weights file {path}: not saved, the state dict does not match the "
                           f"architecture: {problem}")
    bad = _non_finite_key(model_state_dict)
    if bad is not None:
        raise WeightsError(f"weights file {path}: not saved, '{bad}' holds NaN or infinite values "
                           "(did training diverge?)")
    try:
        meta = json.loads(json.dumps(metadata.to_dict()))
    except (TypeError, ValueError) as exc:
        raise WeightsError(
            f"weights file {path}: not saved, the metadata is not plain JSON data ({exc}); "
            "convert numpy values in training with float()/int()/.tolist()"
        ) from exc
    state = {k: v.detach().to("cpu").contiguous() for k, v in model_state_dict.items()}
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "metadata": meta,
               "state_dict": state}
    sidecar = Path(f"{path}.json")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            torch.save(payload, tmp)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        info = {"format": FORMAT, "format_version": FORMAT_VERSION, "weights_file": path.name,
                "sha256": digest, "n_parameters": parameter_count(metadata.architecture),
                "note": "human-readable copy of the metadata; the loader reads only the .pt",
                "metadata": meta}
        sidecar.write_text(json.dumps(info, indent=2) + "\n")
    except OSError as exc:
        raise WeightsError(f"weights file {path}: cannot write it ({exc})") from exc
    return path


def load_weights(path: PathLike) -> tuple[WeightsMetadata, dict[str, torch.Tensor]]:
    """Read and check a file written by ``save_weights``: ``(metadata, state_dict)`` on the CPU."""
    import torch

    path = Path(path)
    if not path.exists():
        raise WeightsError(
            f"weights file {path} does not exist; train one (see the README's Models section) or set"
            " model: null in the sensor config to run without a model"
        )
    if not path.is_file():
        raise WeightsError(f"weights file {path} is not a file; point model.weights at a .pt file")
    size = path.stat().st_size
    if not zipfile.is_zipfile(path):  # torch.save has written zip archives since torch 1.6
        raise WeightsError(
            f"weights file {path} is not a torch file ({size} bytes, not the zip archive "
            "torch.save writes: empty, truncated or some other file); copy it again or re-save "
            "it with microtac_farm.node.model.weights.save_weights"
        )
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*pickle protocol.*")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, EOFError, KeyError, UnpicklingError...
        reason = (str(exc).strip().splitlines() or [""])[0][:160]
        if "Weights only load failed" in str(exc):
            raise WeightsError(
                f"weights file {path} holds Python objects other than tensors and plain data, "
                "so the safe loader (weights_only) refuses it; it was not written by "
                "save_weights. Re-save the model with microtac_farm.node.model.weights.save_weights"
            ) from exc
        raise WeightsError(
            f"weights file {path} is not a readable torch file (empty, truncated or not written by "
            f"torch.save: {type(exc).__name__}: {reason}); copy it again or re-save it with "
            "save_weights"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        hint = ""
        if isinstance(payload, dict) and payload and all(isinstance(v, torch.Tensor)
                                                         for v in payload.values()):
            hint = (" (it looks like a bare state dict: save it with save_weights, which stores "
                    "the architecture and label ranges with it)")
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise WeightsError(
            f"weights file {path} is not a {FORMAT} file (format {found!r}){hint}"
        )
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise WeightsError(
            f"weights file {path} has format_version {version!r}; this microtac-farm reads version "
            f"{FORMAT_VERSION} only: update microtac-farm or re-save the weights with this one"
        )
    try:
        metadata = WeightsMetadata.from_dict(payload.get("metadata"))
    except (ValueError, TypeError) as exc:
        raise WeightsError(f"weights file {path}: bad metadata: {exc}") from exc
    state_dict = payload.get("state_dict")
    if not isinstance(state_dict, dict):
        raise WeightsError(
            f"weights file {path}: no state_dict in it; re-save it with save_weights"
        )
    problem = state_dict_mismatch(state_dict, metadata.architecture)
    if problem:
        raise WeightsError(
            f"weights file {path}: the state dict does not match its architecture "
            f"{metadata.architecture.to_dict()}: {problem}"
        )
    bad = _non_finite_key(state_dict)
    if bad is not None:
        raise WeightsError(f"weights file {path}: '{bad}' holds NaN or infinite values (did "
                           "training diverge?); retrain or use an earlier checkpoint")
    return metadata, state_dict


def load_model(path: PathLike) -> tuple[WeightsMetadata, PoseForceCNN]:
    """``load_weights`` then build the net on the CPU, in eval mode (for tools and fine-tuning)."""
    from microtac_farm.node.model.cnn import PoseForceCNN

    metadata, state_dict = load_weights(path)
    net = PoseForceCNN(metadata.architecture)
    net.load_state_dict(state_dict, strict=True)
    return metadata, net.eval()


def make_untrained_weights(path: PathLike, finger: str | None = None,
                           architecture: CNNArchitecture | None = None,
                           labels: Sequence[LabelSpec] = MICROTAC_LABELS,
                           image: ProcessingConfig | Mapping[str, Any] | None = None,
                           seed: int = 0) -> Path:
    """Save a randomly initialised (seeded) net with ``training={"untrained": True, ...}``.

    For tests and tools. ``architecture`` defaults to ``CNNArchitecture(n_outputs=len(labels))``
    and ``image`` to ``ProcessingConfig(size=(width, height))`` of its input shape. The global
    torch RNG is left as it was.

    >>> import tempfile, os
    >>> p = make_untrained_weights(os.path.join(tempfile.mkdtemp(), "w.pt"), seed=1)
    >>> load_weights(p)[0].training["untrained"]
    True
    """
    import torch

    from microtac_farm.node.model.cnn import PoseForceCNN

    arch = architecture if architecture is not None else CNNArchitecture(n_outputs=len(labels))
    if image is None:
        height, width = arch.input_shape
        image = ProcessingConfig(size=(width, height))
    try:
        metadata = WeightsMetadata(
            architecture=arch, image=image, labels=tuple(labels), finger=finger,
            sensor=f"microtac-{finger}" if finger else "microtac",
            training={"untrained": True, "seed": int(seed)},
        )
    except ValueError as exc:
        raise WeightsError(f"weights file {path}: not saved: {exc}") from exc
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = PoseForceCNN(arch)
    return save_weights(path, net.state_dict(), metadata)
