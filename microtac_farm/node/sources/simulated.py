"""The entry point for simulated fingertips: a renderer turns the fingertip's contact state at a
time into the frame its camera would see, and this source paces it like a camera.

A renderer is any object with ``render(time_s) -> np.ndarray`` (uint8, grey or BGR), optionally
``close()``, given to the constructor. From a sensor config (``type: simulated``) the renderer is the
microTac twin's (``microtac_farm.sim.twin.live.renderer_for``), imported only then: the rest of the
node runtime runs without the simulation.

Example::

    class Flat:
        def render(self, time_s):
            return np.full((720, 1280), 40, np.uint8)

    with SimulatedSource("index", Flat(), rate_hz=60) as src:
        src.next_frame(timeout_s=1).image.shape   # (720, 1280)
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np

from microtac_farm.common.errors import FrameError
from microtac_farm.common.timing import CycleTimer
from microtac_farm.node.sources.base import FrameSource


class Renderer(Protocol):
    def render(self, time_s: float) -> np.ndarray: ...


class SimulatedSource(FrameSource):
    def __init__(self, name: str, renderer: Renderer, rate_hz: float = 60.0):
        super().__init__(name)
        self.renderer = renderer
        self.rate_hz = rate_hz
        self._timer = CycleTimer(1.0 / rate_hz)

    @classmethod
    def from_config(cls, name: str, cfg) -> SimulatedSource:
        from microtac_farm.sim.twin.live import renderer_for

        return cls(name, renderer_for(name, cfg), rate_hz=cfg.rate_hz)

    def _grab(self) -> tuple[np.ndarray, str, float]:
        self._timer.wait()
        exposure_s = time.monotonic()
        image = self.renderer.render(exposure_s)
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise FrameError(f"renderer of '{self.name}' returned an unusable frame: "
                             f"{type(image).__name__} {getattr(image, 'shape', '')}")
        # stamped at the exposure, the moment whose contact the frame shows: the rendering's time
        # (a world query and 1280x720 of drawing, longer on a loaded machine) is part of its age,
        # as a real camera's readout is
        return image, "", exposure_s

    def _release(self) -> None:
        close = getattr(self.renderer, "close", None)
        if callable(close):
            close()

    def health(self) -> dict:
        out = super().health()
        out.update(rate_hz=self.rate_hz, pacing=self._timer.stats())
        return out
