"""ONNX export of a trained model and the ONNX Runtime predictor a sensor node runs (no torch).

The ``.onnx`` file carries the weights' metadata (labels, ranges, image processing, fingertip) in its
``metadata_props``, so a node needs only the ``.onnx`` file. Predictions equal PyTorch's to 1e-4.
``export_onnx`` also writes ``<model>.onnx.json``: the metadata for people, and the SHA-256 of the
``.pt`` it was exported from, by which ``onnx_for`` knows the sibling export is current. Exporting
needs torch and onnx (the ``train`` extra); running needs onnxruntime only.

Example::

    export_onnx("weights/index/model.pt")            # -> weights/index/model.onnx (+ .onnx.json)
    pred = OnnxPredictor("weights/index/model.onnx", threads=1)
    pred.predict(image_90x160_uint8)                 # {'z_mm': ..., 'fz_n': ...}

Sensor config: ``model: {weights: ../../weights/index/model.pt, runtime: onnx}`` runs the
sibling ``model.onnx``; a path ending in ``.onnx`` runs that file.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Optional

import numpy as np

from microtac_farm.common.errors import WeightsError
from microtac_farm.node.model.metadata import WeightsMetadata
from microtac_farm.node.model.predictor import Predictor

METADATA_KEY = "microtac_farm.weights_metadata"
SIDECAR_FORMAT = "microtac-farm/onnx"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def sidecar_path(onnx_path) -> Path:
    """``model.onnx`` -> ``model.onnx.json``."""
    return Path(f"{onnx_path}.json")


def export_onnx(weights_path, out_path: Optional[os.PathLike] = None, opset: int = 17) -> Path:
    """Write ``<weights>.onnx`` (batch dimension dynamic) with the metadata embedded, and
    ``<weights>.onnx.json`` naming the ``.pt``'s SHA-256 (needs torch and onnx)."""
    import onnx
    import torch

    from microtac_farm.node.model.weights import load_model

    weights_path = Path(weights_path)
    out = Path(out_path) if out_path else weights_path.with_suffix(".onnx")
    meta, model = load_model(weights_path)
    h, w = meta.architecture.input_shape
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation and tracer notes
        warnings.simplefilter("ignore")
        torch.onnx.export(model, torch.zeros(1, 1, h, w), str(out), input_names=["image"],
                          output_names=["scaled"], dynamic_axes={"image": {0: "n"}, "scaled": {0: "n"}},
                          opset_version=opset, dynamo=False)
    proto = onnx.load(str(out))
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(meta.to_dict())
    onnx.save(proto, str(out))
    if out_path is None:  # the sibling export: say what it was made from
        info = {"format": SIDECAR_FORMAT, "onnx_file": out.name, "sha256": _sha256(out),
                "source": weights_path.name, "source_sha256": _sha256(weights_path), "opset": opset,
                "note": "human-readable copy of the metadata the .onnx carries; onnx_for runs the "
                        ".onnx in place of the .pt while source_sha256 is the .pt's",
                "metadata": meta.to_dict()}
        sidecar_path(out).write_text(json.dumps(info, indent=2) + "\n")
    return out


def sibling_is_current(weights_path) -> bool:
    """True when ``<weights>.onnx`` exists and its ``.onnx.json`` names this ``.pt``'s SHA-256."""
    path = Path(weights_path)
    sibling = path.with_suffix(".onnx")
    side = sidecar_path(sibling)
    if not (sibling.is_file() and side.is_file() and path.is_file()):
        return False
    try:
        info = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return isinstance(info, dict) and info.get("source_sha256") == _sha256(path)


def onnx_for(weights_path) -> Path:
    """The ONNX model for a weights file: an ``.onnx`` as given; for a ``.pt`` its sibling
    ``.onnx`` when its ``.onnx.json`` names the ``.pt``'s SHA-256 (the shipped models have one), else
    an export cached under ``~/.cache/microtac-farm/onnx/`` keyed by the weights' content, which
    needs torch (the export takes a second or two once)."""
    path = Path(weights_path)
    if path.suffix == ".onnx":
        return path
    if not path.is_file():
        raise WeightsError(f"weights file {path} does not exist")
    if sibling_is_current(path):
        return path.with_suffix(".onnx")
    digest = _sha256(path)[:16]
    cache = Path(os.environ.get("MICROTAC_CACHE", Path.home() / ".cache" / "microtac-farm")) / "onnx"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:  # no writable home (a container, CI): the temporary directory will do
        import tempfile

        cache = Path(tempfile.gettempdir()) / "microtac-farm-onnx"
        cache.mkdir(parents=True, exist_ok=True)
    out = cache / f"{path.parent.name}-{digest}.onnx"
    if not out.is_file():
        try:
            import torch  # noqa: F401  (the export needs it; a node install has none)
        except ImportError as exc:
            raise WeightsError(
                f"weights file {path} has no current ONNX export beside it ({path.with_suffix('.onnx')}"
                f" with a {sidecar_path(path.with_suffix('.onnx')).name} naming this file's SHA-256), "
                "and this install has no torch to export one: run `farm export-onnx --weights "
                f"{path}` where torch is installed, or point model.weights at an .onnx file"
            ) from exc
        tmp = out.with_suffix(f".{os.getpid()}.tmp.onnx")
        export_onnx(path, tmp)
        os.replace(tmp, out)  # atomic: five nodes may export at once
    return out


class OnnxPredictor(Predictor):
    """ONNX Runtime on the CPU (or a provider list); ``threads`` sets intra-op threads."""

    def __init__(self, onnx_path, threads: int = 1, providers: Optional[list] = None) -> None:
        import onnxruntime as ort

        path = Path(onnx_path)
        if not path.is_file():
            raise WeightsError(f"ONNX model {path} does not exist; write it with "
                               "`farm export-onnx --weights <model.pt>`")
        options = ort.SessionOptions()
        if threads > 0:
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), options,
                                                providers=providers or ["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors on a bad file
            raise WeightsError(f"ONNX model {path} cannot be loaded: {exc}") from exc
        raw = self.session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)
        if raw is None:
            raise WeightsError(f"ONNX model {path} carries no microtac-farm metadata; "
                               "export it with `farm export-onnx`")
        try:
            metadata = WeightsMetadata.from_dict(json.loads(raw))
        except (ValueError, json.JSONDecodeError) as exc:
            raise WeightsError(f"ONNX model {path}: unreadable metadata ({exc})") from exc
        super().__init__(metadata, f"ONNX model {path}")
        self.weights_path = path

    def _run(self, images: np.ndarray) -> np.ndarray:
        x = (images.astype(np.float32) / np.float32(255.0))[:, None]
        return self.session.run(None, {"image": x})[0].astype(np.float64)
