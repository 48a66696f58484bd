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
import functools
import hashlib
import json
import os
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Union

import torch

from microtac_farm.common.errors import WeightsError
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.cnn import CNNArchitecture, build_network, parameter_count
from microtac_farm.node.model.labels import MICROTAC_LABELS, LabelSpec
from microtac_farm.node.model.metadata import (
    WeightsMetadata,  # noqa: F401  (re-exported)
    utc_timestamp,
)

FORMAT = "microtac-farm/weights"
FORMAT_VERSION = 1

PathLike = Union[str, "os.PathLike[str]"]


# -- state dict checks ----------------------------------------------------------------------------


def expected_state_shapes(arch: CNNArchitecture) -> dict[str, tuple[int, ...]]:
    """Key -> shape of ``build_network(arch).state_dict()`` (built on the meta device: no memory).

    >>> expected_state_shapes(CNNArchitecture())["head.dense1.weight"]
    (512, 2496)
    """
    return dict(_expected_state_shapes(arch))


@functools.lru_cache(maxsize=16)
def _expected_state_shapes(arch: CNNArchitecture) -> tuple[tuple[str, tuple[int, ...]], ...]:
    with torch.device("meta"):
        net = build_network(arch)
    return tuple((k, tuple(v.shape)) for k, v in net.state_dict().items())


def state_dict_mismatch(state_dict: Mapping[str, Any], arch: CNNArchitecture) -> str | None:
    """None if ``state_dict`` fits ``arch``, else a sentence naming the first mismatching key."""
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


def load_model(path: PathLike) -> tuple[WeightsMetadata, torch.nn.Module]:
    """``load_weights`` then build the net on the CPU, in eval mode (for tools and fine-tuning)."""
    metadata, state_dict = load_weights(path)
    net = build_network(metadata.architecture)
    net.load_state_dict(state_dict, strict=True)
    return metadata, net.eval()


def make_untrained_weights(path: PathLike, finger: str | None = None,
                           architecture: CNNArchitecture | None = None,
                           labels: Sequence[LabelSpec] = MICROTAC_LABELS,
                           image: ProcessingConfig | Mapping[str, Any] | None = None,
                           seed: int = 0, input: str = "frame") -> Path:
    """Save a randomly initialised (seeded) net with ``training={"untrained": True, ...}``.

    For tests and tools. ``architecture`` defaults to ``CNNArchitecture(n_outputs=len(labels))``
    and ``image`` to ``ProcessingConfig(size=(width, height))`` of its input shape. The global
    torch RNG is left as it was.

    >>> import tempfile, os
    >>> p = make_untrained_weights(os.path.join(tempfile.mkdtemp(), "w.pt"), seed=1)
    >>> load_weights(p)[0].training["untrained"]
    True
    """
    arch = architecture if architecture is not None else CNNArchitecture(n_outputs=len(labels))
    if image is None:
        height, width = arch.input_shape
        image = ProcessingConfig(size=(width, height))
    try:
        metadata = WeightsMetadata(
            architecture=arch, image=image, labels=tuple(labels), finger=finger,
            sensor=f"microtac-{finger}" if finger else "microtac",
            training={"untrained": True, "seed": int(seed)}, input=input,
        )
    except ValueError as exc:
        raise WeightsError(f"weights file {path}: not saved: {exc}") from exc
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = build_network(arch)
    return save_weights(path, net.state_dict(), metadata)


def ensemble_weights(members: Sequence[PathLike], out: PathLike) -> Path:
    """One weights file of several models trained apart (``farm ensemble``): the ensemble's
    output is the mean of theirs. They must share the architecture, the image processing, the
    labels (ranges included), the input, the fingertip and the sensor; each one's training record
    is kept under ``training.members``."""
    if len(members) < 2:
        raise WeightsError(f"an ensemble needs at least two weights files, got {len(members)}")
    loaded = [load_weights(p) for p in members]
    first_path, (first, _) = members[0], loaded[0]
    if first.architecture.members != 1:
        raise WeightsError(f"weights file {first_path} is already an ensemble")
    for path, (meta, _) in zip(members[1:], loaded[1:]):
        for name in ("architecture", "image", "labels", "input", "finger", "sensor"):
            if getattr(meta, name) != getattr(first, name):
                raise WeightsError(f"weights file {path}: its {name} differs from {first_path}'s "
                                   f"({getattr(meta, name)!r} against {getattr(first, name)!r}); "
                                   "the members of an ensemble read the same input the same way")
    state = {f"members.{i}.{k}": v for i, (_, sd) in enumerate(loaded) for k, v in sd.items()}
    arch = dataclasses.replace(first.architecture, members=len(members))
    training = {"strategy": "ensemble",
                "members": [{"weights": str(p), **meta.training} for p, (meta, _) in zip(members, loaded)]}
    meta = dataclasses.replace(first, architecture=arch, training=training, created=utc_timestamp())
    return save_weights(out, state, meta)
