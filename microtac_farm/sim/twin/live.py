"""The live simulated source of a sensor node: the microTac twin rendering a fingertip's contact state.

A renderer asks a *contact-state provider* where the surface is against its fingertip at a time and
renders what that fingertip's camera sees with the finger's own ``TwinSensor`` (its manufacturing
variation fixed by ``seed``). ``microtac_farm.node.sources.simulated.SimulatedSource`` paces it like a
camera and the node processes its frames as it would a camera's.

Providers (``ContactStateProvider``: ``contact_pose(finger, time_s) -> ContactPose``):

- ``ScriptedContact``: a repeating, deterministic script (a pure function of time), usable now.
  Scripts (one period each, ``period_s``): ``tap_shear`` (no contact, press to ``depth_mm``, shear
  round a circle of radius ``shear_mm``, back to the centre, release, no contact), ``tap_shear_line``
  (press, shear along +x to ``shear_mm`` and back, release: the committed recordings), ``tap``
  (press, hold, release) and ``none`` (never in contact).
- ``microtac_farm.sim.world.provider.WorldContactProvider``: the world service's solved contact
  of this fingertip. A provider that solves its own contacts offers ``contact(finger, time_s) ->
  twin.contact.Contact`` instead of ``contact_pose``; the renderer prefers it and renders that
  contact as solved (``TwinSensor.render_contact``), so the forces the world reports are the ones
  the frame shows. A provider's ``close()``, when it has one, is called when the source closes.

Script time starts at the first ``render`` call (so a node starts out of contact) unless
``time_origin_s`` is given; ``phase_s`` shifts a finger's script against the others'.

Example sensor config (``configs/sensors/<finger>.yaml``; ``renderer_for`` builds it)::

    source: {type: simulated, rate_hz: 60, script: {script: tap_shear}}

A live node's SSIM reference should be processed like its frames: take it with the node's
``capture_reference()`` while out of contact (every script starts out of contact), or give a
full-size ``TwinRenderer.reference_frame()`` written to a file; the committed recordings' 240x135
reference (area-averaged) caps a live node's SSIM at about 0.98.

Example::

    renderer = make_renderer("index", script="tap_shear", period_s=4.0, time_origin_s=0.0)
    frame = renderer.render(1.5)           # (720, 1280) uint8, pressed and shearing
    renderer.last_contact.fz_n             # the normal force that frame was rendered from
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Optional, Protocol, runtime_checkable

import numpy as np

from microtac_farm.common.errors import ConfigError
from microtac_farm.sim.twin.contact import Contact, ContactPose
from microtac_farm.sim.twin.geometry import make_sensor_params
from microtac_farm.sim.twin.sensor import TwinSensor


@runtime_checkable
class ContactStateProvider(Protocol):
    """Where the surface is against a fingertip at a time (the paper's pose labels: z, alpha, beta,
    x, y in mm and degrees)."""

    def contact_pose(self, finger: str, time_s: float) -> ContactPose: ...


# -- scripts: phase u in [0, 1) of one period -> pose ----------------------------------------------
def _ease(u: float) -> float:
    """0 -> 1 with zero slope at both ends (a robot's smooth move)."""
    u = min(max(u, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * u)


def _ramp(u: float, start: float, end: float) -> float:
    return _ease((u - start) / (end - start))


def _press(u: float, press: tuple[float, float], release: tuple[float, float]) -> float:
    """Fraction of the full depth: 0 before ``press``, 1 between, back to 0 through ``release``."""
    return _ramp(u, *press) * (1.0 - _ramp(u, *release))


def _script_tap_shear(u: float, s: ScriptedContact) -> ContactPose:
    """0-0.15 free; 0.15-0.30 press; 0.30-0.375 shear out along +x to shear_mm; 0.375-0.725 once
    round the circle; 0.725-0.80 back to the centre; 0.80-0.92 release; 0.92-1 free."""
    depth = s.depth_mm * _press(u, (0.15, 0.30), (0.80, 0.92))
    radius = s.shear_mm * _ramp(u, 0.30, 0.375) * (1.0 - _ramp(u, 0.725, 0.80))
    angle = 2.0 * math.pi * min(max((u - 0.375) / 0.35, 0.0), 1.0)
    return ContactPose(depth, s.alpha_deg, s.beta_deg, radius * math.cos(angle), radius * math.sin(angle))


def _script_tap_shear_line(u: float, s: ScriptedContact) -> ContactPose:
    """0-0.125 free; 0.125-0.30 press; 0.35-0.55 shear along +x to shear_mm; 0.55-0.75 back;
    0.75-0.90 release; 0.90-1 free."""
    depth = s.depth_mm * _press(u, (0.125, 0.30), (0.75, 0.90))
    x = s.shear_mm * _ramp(u, 0.35, 0.55) * (1.0 - _ramp(u, 0.55, 0.75))
    return ContactPose(depth, s.alpha_deg, s.beta_deg, x, 0.0)


def _script_tap(u: float, s: ScriptedContact) -> ContactPose:
    """0-0.2 free; 0.2-0.4 press; hold; 0.6-0.8 release; 0.8-1 free."""
    return ContactPose(s.depth_mm * _press(u, (0.2, 0.4), (0.6, 0.8)), s.alpha_deg, s.beta_deg)


def _script_none(u: float, s: ScriptedContact) -> ContactPose:
    return ContactPose()


SCRIPTS: dict[str, Callable[[float, ScriptedContact], ContactPose]] = {
    "tap_shear": _script_tap_shear,
    "tap_shear_line": _script_tap_shear_line,
    "tap": _script_tap,
    "none": _script_none,
}


@dataclass(frozen=True)
class ScriptedContact:
    """A repeating contact script, the same for every finger unless ``phase_s`` differs; a pure
    function of time (no state), so a run is reproducible frame by frame."""

    script: str = "tap_shear"
    period_s: float = 4.0
    depth_mm: float = 2.0  # the paper's z range is 0-4 mm
    shear_mm: float = 1.0  # within the paper's +-2 mm; slip starts near 3 mm at z = 2 mm
    alpha_deg: float = 0.0
    beta_deg: float = 0.0
    phase_s: float = 0.0

    def __post_init__(self) -> None:
        if self.script not in SCRIPTS:
            raise ValueError(f"script {self.script!r} is not one of {sorted(SCRIPTS)}")
        if not self.period_s > 0:
            raise ValueError(f"period_s must be positive, got {self.period_s}")
        if self.depth_mm < 0:
            raise ValueError(f"depth_mm must be >= 0, got {self.depth_mm}")

    def phase(self, time_s: float) -> float:
        """Where in the period ``time_s`` falls, in [0, 1)."""
        return ((time_s + self.phase_s) / self.period_s) % 1.0

    def contact_pose(self, finger: str, time_s: float) -> ContactPose:
        return SCRIPTS[self.script](self.phase(time_s), self)

    def describe(self) -> dict:
        return {"provider": "scripted", "script": self.script, "period_s": self.period_s,
                "depth_mm": self.depth_mm, "shear_mm": self.shear_mm, "alpha_deg": self.alpha_deg,
                "beta_deg": self.beta_deg, "phase_s": self.phase_s}


class TwinRenderer:
    """``render(time_s)``: the provider's contact state at that time, rendered by this finger's twin.

    ``last_pose`` and ``last_contact`` hold what the latest frame was rendered from."""

    def __init__(self, finger: str, provider: Any, seed: int = 0, noise: bool = True,
                 time_origin_s: Optional[float] = None, sensor: Optional[TwinSensor] = None):
        self.finger = finger
        self.provider = provider
        self.seed = seed
        self.noise = noise
        self.sensor = sensor or TwinSensor(make_sensor_params(finger, seed))
        self.time_origin_s = time_origin_s
        self.last_pose: Optional[ContactPose] = None
        self.last_contact: Optional[Contact] = None
        self._solves_contacts = callable(getattr(provider, "contact", None))

    def script_time(self, time_s: float) -> float:
        if self.time_origin_s is None:
            self.time_origin_s = time_s
        return time_s - self.time_origin_s

    def render(self, time_s: float) -> np.ndarray:
        t = self.script_time(time_s)
        if self._solves_contacts:
            contact = self.provider.contact(self.finger, t)
            frame = self.sensor.render_contact(contact, add_noise=self.noise)
        else:
            pose = self.provider.contact_pose(self.finger, t)
            frame, contact = self.sensor.observe(pose, add_noise=self.noise)
        self.last_pose, self.last_contact = contact.pose, contact
        return frame

    def reference_frame(self) -> np.ndarray:
        """The no-contact frame (noise-free), as a node's reference."""
        return self.sensor.reference_frame()

    def close(self) -> None:
        close = getattr(self.provider, "close", None)
        if callable(close):
            close()


def make_renderer(finger: str, seed: int = 0, script: str = "tap_shear", period_s: float = 4.0,
                  depth_mm: float = 2.0, shear_mm: float = 1.0, alpha_deg: float = 0.0,
                  beta_deg: float = 0.0, phase_s: float = 0.0, noise: bool = True,
                  time_origin_s: Optional[float] = None, provider: Any = None) -> TwinRenderer:
    """A renderer of this finger's twin. Without ``provider`` the contact follows
    ``ScriptedContact(script, period_s, depth_mm, ...)``; a ``provider`` object (``contact`` or
    ``contact_pose``) replaces the script."""
    if provider is not None:
        if not any(callable(getattr(provider, m, None)) for m in ("contact", "contact_pose")):
            raise ConfigError(f"twin renderer for '{finger}': contact provider {provider!r} has neither"
                              " contact_pose(finger, time_s) nor contact(finger, time_s)")
        state = provider
    else:
        try:
            state = ScriptedContact(script=script, period_s=float(period_s), depth_mm=float(depth_mm),
                                    shear_mm=float(shear_mm), alpha_deg=float(alpha_deg),
                                    beta_deg=float(beta_deg), phase_s=float(phase_s))
        except ValueError as exc:
            raise ConfigError(f"twin renderer for '{finger}': {exc}") from exc
    return TwinRenderer(finger, state, seed=int(seed), noise=bool(noise), time_origin_s=time_origin_s)


def renderer_for(finger: str, cfg) -> TwinRenderer:
    """The renderer a ``SimulatedSourceConfig`` describes: the world service's contact
    (``world``) or a script (``script``)."""
    if cfg.world is not None:
        from microtac_farm.sim.world.provider import WorldContactProvider  # Pyro5: only on the world

        w = cfg.world
        provider = WorldContactProvider(finger, w.uri, w.ns_host, w.ns_port, w.timeout_s)
        return make_renderer(finger, seed=cfg.seed, noise=cfg.noise, provider=provider)
    return make_renderer(finger, seed=cfg.seed, noise=cfg.noise, **dataclasses.asdict(cfg.script))
