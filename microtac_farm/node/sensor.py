"""The sensor object: one microTac fingertip's capture, processing, SSIM and model, in plain Python.

``VirtualSensor`` is what a sensor node serves over Pyro5 (``microtac_farm.node``), and it works
without any network, which is how the tests use it. A pipeline thread processes every new frame as it
arrives (process -> SSIM -> predict) and keeps the newest ``Reading``, so the control loop's call
(``read()`` or ``read_next()``) answers at once with plain floats.

Example::

    from microtac_farm.node.config import load_sensor_config
    with VirtualSensor(load_sensor_config("configs/sensors/index.yaml")) as sensor:
        reading = sensor.read_next(timeout_s=1.0)
        reading["finger"], reading["frame_index"], reading["ssim"], reading["predictions"]
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Optional

import numpy as np

from microtac_farm.common.config import to_plain as _plain
from microtac_farm.common.errors import (
    ConfigError,
    CorruptFrameError,
    FrameError,
    FrameSizeError,
    NoPredictionsError,
    SourceClosedError,
    StaleFrameError,
    WeightsError,
)
from microtac_farm.common.recordings import load_frame
from microtac_farm.node.config import SensorConfig
from microtac_farm.node.processing import SSIMReference, process_frame
from microtac_farm.node.reading import process, read_frame
from microtac_farm.node.sources import Frame, FrameSource, build_source

log = logging.getLogger(__name__)

IMAGE_STAGES = ("raw", "processed", "reference")


def image_payload(image: np.ndarray, frame_index: int = -1) -> dict:
    """An image as plain types for the wire: bytes plus shape and dtype, never nested lists."""
    image = np.ascontiguousarray(image)
    return {"data": image.tobytes(), "shape": list(image.shape), "dtype": str(image.dtype),
            "frame_index": int(frame_index)}


def image_from_payload(payload: dict) -> np.ndarray:
    """Inverse of ``image_payload`` (accepts serpent's base64 form too)."""
    data = payload["data"]
    if isinstance(data, dict):  # serpent encodes bytes as {"data": base64, "encoding": "base64"}
        import serpent

        data = serpent.tobytes(data)
    return np.frombuffer(data, dtype=np.dtype(payload["dtype"])).reshape(payload["shape"])


class VirtualSensor:
    """Capture, process, predict and compare one fingertip's frames. Thread-safe for readers."""

    def __init__(self, config: SensorConfig, source: Optional[FrameSource] = None,
                 predictor=None, stage_history: int = 600, recent_frames: int = 240):
        self.config = config
        self.finger = config.finger
        self.predictor = predictor if predictor is not None else self._load_predictor(config)
        if self.predictor is not None:
            self._check_model_matches(self.predictor.metadata)
        self._reference_image = self._load_reference(config)
        if self.predictor is not None and self._reference_image is not None:
            self.predictor.set_reference(self._reference_image)
        self._ssim = SSIMReference(self._reference_image) if self._reference_image is not None else None
        self.source = source if source is not None else build_source(config.finger, config.source)
        self._cond = threading.Condition()
        self._latest_reading: Optional[dict] = None
        self._latest_frame: Optional[Frame] = None
        self._latest_processed: Optional[np.ndarray] = None
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._stage_ms = {k: collections.deque(maxlen=stage_history)
                          for k in ("process", "ssim", "predict", "total")}
        self.pipeline_error: Optional[str] = None
        # frames of another size than the node's (processing.input_size, or the first frame's)
        size = config.processing.input_size
        self._frame_size: Optional[tuple[int, int]] = None if size is None else (int(size[0]), int(size[1]))
        self._source_ended = False  # the source ended as it should (a replay's end, a close)
        self.frames_refused = 0  # refused for their size
        self.frames_resized = 0  # of another size, resized (processing.resize_other_sizes)
        # the newest readings and their processed frames, (frame index, reading, image), for a
        # recorder to fetch; ``processed_n`` counts every frame processed, so a gap shows a loss
        self._recent: collections.deque = collections.deque(maxlen=recent_frames)
        self.processed_n = 0

    # -- construction checks ------------------------------------------------------------------
    @staticmethod
    def _load_predictor(config: SensorConfig):
        if config.model is None:
            return None
        from microtac_farm.node.model.predictor import load_predictor

        try:
            return load_predictor(config.model)
        except WeightsError as exc:
            raise WeightsError(f"sensor '{config.finger}' ({config.config_path}): {exc}") from exc

    def _check_model_matches(self, meta) -> None:
        """Refuse weights trained for another fingertip or on differently processed images.

        The crop box is left out: it is the camera's calibration on this node, not the model's."""
        where = f"sensor '{self.finger}' ({self.config.config_path})"
        weights = self.config.model.weights
        if meta.finger is not None and meta.finger != self.finger:
            raise WeightsError(f"{where}: weights {weights} were trained for the"
                               f" '{meta.finger}' fingertip, not '{self.finger}'")
        diffs = {k: v for k, v in meta.processing_differences(self.config.processing).items()
                 if k != "bbox" and _plain(v[0]) != _plain(v[1])}
        if diffs:
            listed = "; ".join(f"{k}: model {_plain(a)} vs config {_plain(b)}" for k, (a, b) in diffs.items())
            raise WeightsError(f"{where}: weights {weights} were trained on differently processed"
                               f" images ({listed}); set processing to match the model")

    def _load_reference(self, config: SensorConfig) -> Optional[np.ndarray]:
        if config.reference is None:
            # the usual start (the experiments capture one with the hand open): said, not warned
            log.info("sensor '%s' has no reference frame yet: SSIM is unavailable until one is "
                     "captured (capture_reference())", self.finger)
            return None
        try:
            image = load_frame(config.reference)
        except CorruptFrameError as exc:
            raise ConfigError(
                f"sensor '{self.finger}' ({config.config_path}): reference frame: {exc}") from exc
        try:
            return process_frame(image, config.processing)
        except ValueError as exc:
            raise ConfigError(f"sensor '{self.finger}' ({config.config_path}): reference frame "
                              f"{config.reference}: {exc}") from exc

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> VirtualSensor:
        if self._thread is None:
            self.source.start()
            self._thread = threading.Thread(target=self._pipeline, name=f"pipeline-{self.finger}",
                                            daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self.source.close()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(2.0)

    def __enter__(self) -> VirtualSensor:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the four stages, usable one by one ---------------------------------------------------
    def capture(self, timeout_s: Optional[float] = 1.0) -> Frame:
        """The next new frame from the source (blocks up to ``timeout_s``)."""
        return self.source.next_frame(timeout_s=timeout_s)

    def process(self, frame) -> np.ndarray:
        """Grey, crop, threshold/mask if configured, resize: a (135, 240) uint8 image by default.

        A frame of another size than the node's frames is counted and refused (``FrameSizeError``),
        or, with ``processing.resize_other_sizes``, counted and processed like the others."""
        image = frame.image if isinstance(frame, Frame) else frame
        self._check_size(image, frame.index if isinstance(frame, Frame) else None)
        return process(self.finger, image, self.config.processing)

    def _check_size(self, image: np.ndarray, index: Optional[int]) -> None:
        shape = getattr(image, "shape", ())
        if len(shape) < 2:
            raise FrameError(f"sensor '{self.finger}': a frame must be an image, got shape {shape}")
        size = (int(shape[1]), int(shape[0]))
        with self._cond:
            if self._frame_size is None:
                self._frame_size = size
                return
            if size == self._frame_size:
                return
            if self.config.processing.resize_other_sizes:
                self.frames_resized += 1
                return
            self.frames_refused += 1
            refused = self.frames_refused
        which = "" if index is None else f" #{index}"
        raise FrameSizeError(
            f"sensor '{self.finger}': frame{which} is {size[0]}x{size[1]}, the node's frames are"
            f" {self._frame_size[0]}x{self._frame_size[1]}: refused ({refused} so far; set"
            " processing.resize_other_sizes to resize them instead)")

    @property
    def source_failed(self) -> Optional[str]:
        """Why the frame source gave up (an error, not a close or a replay's end), or None."""
        if self._stop.is_set() or self._thread is None or self._thread.is_alive() or self._source_ended:
            return None
        return self.pipeline_error or "the pipeline stopped"

    def predict(self, processed: np.ndarray) -> dict:
        """Named predictions in physical units; ``NoPredictionsError`` on a node without a model."""
        if self.predictor is None:
            raise NoPredictionsError(f"sensor '{self.finger}' runs no model: it has no predictions")
        return self.predictor.predict(processed)

    @property
    def has_reference(self) -> bool:
        return self._ssim is not None

    def similarity(self, processed: np.ndarray) -> float:
        """SSIM of a processed frame against the no-contact reference (1.0 = undeformed)."""
        if self._ssim is None:
            raise FrameError(f"sensor '{self.finger}' has no reference frame; capture_reference() first")
        return self._ssim.score(processed)

    def capture_reference(self, timeout_s: float = 1.0) -> np.ndarray:
        """Take the next frame as the no-contact reference (the sensor must not be touching)."""
        processed = self.process(self.capture(timeout_s))
        with self._cond:
            self._reference_image = processed
            self._ssim = SSIMReference(processed)
            if self.predictor is not None:
                self.predictor.set_reference(processed)
        return processed

    # -- the control loop's call --------------------------------------------------------------
    def _make_reading(self, frame: Frame) -> tuple[dict, np.ndarray]:
        self._check_size(frame.image, frame.index)
        out = read_frame(self.finger, frame.image, self.config.processing, self._ssim, self.predictor)
        for key, dt in out.stage_s.items():
            self._stage_ms[key].append(dt * 1e3)
        reading = {
            "finger": self.finger,
            "frame_index": int(frame.index),
            "capture_time_s": float(frame.capture_time_s),
            "ssim": out.ssim,
            "predictions": out.predictions,
            "has_predictions": out.predictions is not None,
        }
        return reading, out.processed

    def _pipeline(self) -> None:
        index = -1
        while not self._stop.is_set():
            try:
                frame = self.source.next_frame(index, timeout_s=0.5)
            except StaleFrameError:
                continue
            except FrameError as exc:  # the source ended or failed: readers are told why
                self.pipeline_error = str(exc)
                self._source_ended = isinstance(exc, SourceClosedError)
                with self._cond:
                    self._cond.notify_all()
                return
            index = frame.index
            try:
                reading, processed = self._make_reading(frame)
            except (FrameError, ValueError) as exc:
                self.pipeline_error = str(exc)
                log.error("sensor '%s': frame #%d skipped: %s", self.finger, frame.index, exc)
                continue
            with self._cond:
                self._latest_reading = reading
                self._latest_frame = frame
                self._latest_processed = processed
                self.processed_n += 1
                reading["processed_n"] = self.processed_n
                self._recent.append((int(frame.index), reading, processed))
                self._cond.notify_all()

    def _stamp(self, reading: dict) -> dict:
        """Add the reply time and the source's state now (a frozen camera shows here)."""
        out = dict(reading)
        out["node_time_s"] = time.monotonic()
        failed = self.source_failed
        out["problem"] = f"frame source gave up: {failed}" if failed else self.source.problem()
        return out

    def read(self) -> dict:
        """The newest reading (``StaleFrameError`` if none yet): plain floats, ints, str, None."""
        with self._cond:
            reading = self._latest_reading
        if reading is None:
            raise StaleFrameError(f"sensor '{self.finger}' has no reading yet"
                                  + (f": {self.pipeline_error}" if self.pipeline_error else ""))
        return self._stamp(reading)

    def read_next(self, after_index: int = -1, timeout_s: float = 0.5) -> Optional[dict]:
        """Block until a reading newer than ``after_index``; ``None`` if none within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest_reading is None or self._latest_reading["frame_index"] <= after_index:
                if self._stop.is_set() or (self._thread is not None and not self._thread.is_alive()):
                    raise FrameError(f"sensor '{self.finger}' stopped: {self.pipeline_error or 'closed'}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            reading = self._latest_reading
        return self._stamp(reading)

    def image(self, stage: str = "processed") -> dict:
        """The newest raw or processed frame, or the reference, as ``image_payload``."""
        if stage not in IMAGE_STAGES:
            raise ValueError(f"stage {stage!r} is not one of {IMAGE_STAGES}")
        with self._cond:
            frame, processed, reference = self._latest_frame, self._latest_processed, self._reference_image
        if stage == "reference":
            if reference is None:
                raise FrameError(f"sensor '{self.finger}' has no reference frame")
            return image_payload(reference)
        if frame is None:
            raise StaleFrameError(f"sensor '{self.finger}' has no frame yet")
        return image_payload(frame.image if stage == "raw" else processed, frame.index)

    def newest(self) -> tuple[Frame, np.ndarray]:
        """The newest frame the pipeline processed and its processed image."""
        with self._cond:
            frame, processed = self._latest_frame, self._latest_processed
        if frame is None:
            raise StaleFrameError(f"sensor '{self.finger}' has no frame yet"
                                  + (f": {self.pipeline_error}" if self.pipeline_error else ""))
        return frame, processed

    def recent(self, after_index: int = -1, max_n: int = 60) -> list[tuple[int, dict, np.ndarray]]:
        """The readings newer than ``after_index`` still held (oldest first, at most ``max_n``), each
        with its processed frame: (frame index, reading, image)."""
        with self._cond:
            newer = [item for item in self._recent if item[0] > after_index]
        return newer[:max_n]

    def stage_stats(self) -> dict:
        out = {}
        for key, values in self._stage_ms.items():
            if values:
                arr = np.asarray(values)
                out[key] = {"p50_ms": float(np.percentile(arr, 50)), "p99_ms": float(np.percentile(arr, 99)),
                            "n": int(arr.size)}
        return out

    def info(self) -> dict:
        """Plain-typed description: finger, config, model metadata, source health, stage timings."""
        model = None
        if self.predictor is not None:
            model = {"weights": self.config.model.weights, "outputs": list(self.predictor.output_keys),
                     "metadata": self.predictor.metadata.to_dict(),
                     "ready": self.predictor.ready}  # False: it needs the reference frame first
        return {
            "finger": self.finger,
            "config_path": self.config.config_path,
            "config": self.config.to_dict(),
            "has_model": self.predictor is not None,
            "has_reference": self._ssim is not None,
            "model": model,
            "source": self.source.health(),
            "stages": self.stage_stats(),
            "pipeline_error": self.pipeline_error,
            "source_failed": self.source_failed,
            "frames_refused": self.frames_refused,
            "frames_resized": self.frames_resized,
        }
