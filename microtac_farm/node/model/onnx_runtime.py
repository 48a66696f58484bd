"""ONNX export of a trained model and an ONNX Runtime predictor, for nodes without PyTorch speed.

The ``.onnx`` file carries the weights' metadata (labels, ranges, image processing, fingertip) in its
``metadata_props``, so a node needs only the ``.onnx`` file. Predictions equal PyTorch's to 1e-4.

Example::

    export_onnx("weights/index/model.pt")            # -> weights/index/model.onnx
    pred = OnnxPredictor("weights/index/model.onnx", threads=1)
    pred.predict(image_135x240_uint8)                # {'z_mm': ..., 'fz_n': ...}

Sensor config: ``model: {weights: ../../weights/index/model.onnx, runtime: onnx}``.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Optional

import numpy as np

from microtac_farm.common.errors import WeightsError
from microtac_farm.node.model.predictor import Predictor
from microtac_farm.node.model.weights import WeightsMetadata, load_model

METADATA_KEY = "microtac_farm.weights_metadata"


def export_onnx(weights_path, out_path: Optional[os.PathLike] = None, opset: int = 17) -> Path:
    """Write ``<weights>.onnx`` (batch dimension dynamic) with the metadata embedded."""
    import onnx
    import torch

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
    return out


def onnx_for(weights_path) -> Path:
    """The ONNX model for a weights file: an ``.onnx`` as given; for a ``.pt`` its sibling
    ``.onnx`` if present, else an export cached under ``~/.cache/microtac-farm/onnx/`` keyed by the
    weights' content (the shipped fingertip models keep only the ``.pt`` in git, 20 MB being the
    budget; the export takes a second or two once)."""
    import hashlib

    path = Path(weights_path)
    if path.suffix == ".onnx":
        return path
    sibling = path.with_suffix(".onnx")
    if sibling.is_file() and sibling.stat().st_mtime >= path.stat().st_mtime:
        return sibling
    if not path.is_file():
        raise WeightsError(f"weights file {path} does not exist")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    cache = Path(os.environ.get("MICROTAC_CACHE", Path.home() / ".cache" / "microtac-farm")) / "onnx"
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:  # no writable home (a container, CI): the temporary directory will do
        import tempfile

        cache = Path(tempfile.gettempdir()) / "microtac-farm-onnx"
        cache.mkdir(parents=True, exist_ok=True)
    out = cache / f"{path.parent.name}-{digest}.onnx"
    if not out.is_file():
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
