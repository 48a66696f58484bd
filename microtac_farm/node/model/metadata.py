"""A trained model's metadata (``WeightsMetadata``), without PyTorch: the ``.pt`` weights file and
the ``.onnx`` export carry the same dict, so a sensor node reads it with neither torch nor onnx.

>>> from microtac_farm.node.model.labels import MICROTAC_LABELS
>>> m = WeightsMetadata(CNNArchitecture(), ProcessingConfig(), MICROTAC_LABELS, finger="index")
>>> m.processing().size, [s.name for s in m.labels][:2]
((240, 135), ['z', 'alpha'])
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from microtac_farm import FINGERS
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.architecture import CNNArchitecture
from microtac_farm.node.model.labels import LabelSpec, output_keys
from microtac_farm.node.processing.reference import INPUTS


def utc_timestamp() -> str:
    """Now, in UTC, to the second (ISO 8601): when a weights file was made."""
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
    ``training`` is free, JSON-ready data (epochs, losses, data set names); ``input`` is what the
    network reads (``microtac_farm.node.processing.reference.INPUTS``): the processed frame, or its
    difference from the sensor's no-contact reference frame.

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
    created: str = field(default_factory=utc_timestamp)
    training: dict[str, Any] = field(default_factory=dict)
    input: str = "frame"

    def __post_init__(self) -> None:
        if self.input not in INPUTS:
            raise ValueError(f"input {self.input!r} is not one of {list(INPUTS)}")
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
            "input": self.input,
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
