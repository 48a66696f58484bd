"""Typed gains and parameters of the controllers, with the paper's Appendix C as defaults.

``configs/gains.yaml`` holds the same PID and leader-follower numbers with comments naming the
paper's table, and the shear-rate window, output scale and K_D tuned to the paper's criteria on the
simulated rig (the defaults here are the paper's: 50 samples at 60 Hz, 1 tick/s per unit, K_D 0.01);
the loader rejects unknown keys and non-numeric values with a ``ConfigError`` that names the file and
the key. The shear-rate window is one field, ``window_s``, in seconds.

Example:

>>> from control_pc.controllers.config import ControlGains, load_gains
>>> gains = load_gains()  # configs/gains.yaml
>>> gains.force_feedback.pid.kp, gains.gravity_scaled.pid_x.kp, gains.leader_follower.k0
(110.0, 300.0, (500.0, 500.0, 1500.0))
>>> load_gains(overrides={"force_feedback.pid.kp": 120}).force_feedback.pid.kp
120.0
>>> load_gains().force_feedback.pid.kp == ControlGains().force_feedback.pid.kp  # the paper's K_P
True
>>> load_gains().force_feedback.window_s  # tuned: 15 samples at 60 Hz
0.25
>>> round(ControlGains().force_feedback.window_s * 60)  # the paper's 50 samples
50
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

from control_pc.controllers.grasp_frame import RATE_METHODS
from microtac_farm import resources
from microtac_farm.common.config import build, merge, read_yaml_mapping
from microtac_farm.common.errors import ConfigError


def default_gains_path() -> Path:
    """``configs/gains.yaml`` of the data root (``microtac_farm.resources``)."""
    return resources.data_path("configs", "gains.yaml")


#: The hand's default position range in encoder ticks (0 open, about 19000 closed); pass the range the
#: device reports (``Hand.limits_ticks``) to the controllers instead where one is at hand.
DEFAULT_POSITION_LIMITS_TICKS = (0.0, 19000.0)


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    _finite(name, value)
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


@dataclass(frozen=True)
class PIDGains:
    """Gains of one PID (see ``control_pc.controllers.pid.PID`` for the units of each term)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    derivative_tau_s: float = 0.0  # first-order low-pass on the derivative; 0: unfiltered
    output_limits: Optional[tuple[float, float]] = None  # (low, high) of the output; None: unlimited
    integral_limit: Optional[float] = None  # |ki * integral| never exceeds this; None: unlimited

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "derivative_tau_s"):
            _non_negative(name, getattr(self, name))
        if self.output_limits is not None:
            low, high = self.output_limits
            _finite("output_limits[0]", low)
            _finite("output_limits[1]", high)
            if not low < high:
                raise ValueError(f"output_limits {list(self.output_limits)} must be [low, high], low < high")
        if self.integral_limit is not None:
            _positive("integral_limit", self.integral_limit)


@dataclass(frozen=True)
class GentleGraspConfig:
    """The two sequential proportional controllers of the gentle grasp (mean SSIM over the sensors).

    The SSIM numbers are placeholders until they are calibrated against the (simulated) sensors.
    """

    contact_threshold: float = 0.98  # mean SSIM >= this: no contact yet (approach law)
    set_point: float = 0.93  # mean SSIM the contact law holds
    tolerance: float = 0.005  # |SSIM - set_point| below this counts as on the set point
    hold_ticks: int = 10  # consecutive ticks on the set point before the grasp counts as established
    k_approach: float = 0.05  # approach step = k_approach * (closed limit - position), per tick
    max_approach_step_ticks: float = 100.0  # largest approach step per tick
    k_contact_ticks: float = 400.0  # contact step = k_contact_ticks * (SSIM - set_point), per tick
    max_contact_step_ticks: float = 30.0  # largest contact step per tick, either way

    def __post_init__(self) -> None:
        for name in ("contact_threshold", "set_point"):
            value = getattr(self, name)
            _finite(name, value)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {value!r}")
        if not self.set_point < self.contact_threshold:
            raise ValueError(
                f"set_point {self.set_point} must be below contact_threshold {self.contact_threshold}"
                " (the contact law holds a deformation the approach law has already detected)")
        _positive("tolerance", self.tolerance)
        if self.hold_ticks < 1:
            raise ValueError(f"hold_ticks must be >= 1, got {self.hold_ticks}")
        _positive("k_approach", self.k_approach)
        _positive("max_approach_step_ticks", self.max_approach_step_ticks)
        _positive("k_contact_ticks", self.k_contact_ticks)
        _positive("max_contact_step_ticks", self.max_contact_step_ticks)


#: the microTac camera's frame rate, the control loop's nominal rate (``LoopConfig.rate_hz``)
CAMERA_RATE_HZ = 60.0

#: the paper's shear-rate window: 50 samples at the camera's rate
PAPER_WINDOW_S = 50 / CAMERA_RATE_HZ


def _check_rate(rate: str) -> None:
    if rate not in RATE_METHODS:
        raise ValueError(f"rate must be one of {', '.join(RATE_METHODS)}, got {rate!r}")


@dataclass(frozen=True)
class GripCeilingConfig:
    """The held object's calibration for the grip ceiling (``control_pc.controllers.grip_ceiling``):
    its crush line (the summed normal force that buckles it, empty and full), the fill that is full,
    its own mass, the wedge that lets the normal force carry part of the load, and the share of the
    crush force the grasp may use. The defaults are the paper's cup as the simulated world models it
    (docs/world.md); a real cup's come from pressing it empty and full on a force gauge."""

    crush_empty_n: float = 1.8
    crush_full_n: float = 9.0
    capacity_kg: float = 0.3
    object_mass_kg: float = 0.01
    wedge_deg: float = 12.0
    fraction: float = 1.0  # the share of the crush force the grasp may use
    # while the shear rate has been over fast_rate_n_per_s within the last fast_hold_s, the lower
    # fast_fraction applies (None: fraction throughout)
    fast_fraction: Optional[float] = None
    fast_rate_n_per_s: float = 1.0
    fast_hold_s: float = 1.5
    gain_ticks_per_s_per_n: float = 500.0  # closing rate per newton of margin left under the ceiling

    def __post_init__(self) -> None:
        _positive("crush_empty_n", self.crush_empty_n)
        _positive("capacity_kg", self.capacity_kg)
        _non_negative("object_mass_kg", self.object_mass_kg)
        _positive("gain_ticks_per_s_per_n", self.gain_ticks_per_s_per_n)
        if self.crush_full_n < self.crush_empty_n:
            raise ValueError(f"crush_full_n ({self.crush_full_n:g}) must be at least crush_empty_n"
                             f" ({self.crush_empty_n:g})")
        if not 0 <= self.wedge_deg < 90:
            raise ValueError(f"wedge_deg must be in [0, 90), got {self.wedge_deg!r}")
        for name in ("fraction", "fast_fraction"):
            value = getattr(self, name)
            if value is not None and not 0 < value <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {value!r}")
        _positive("fast_rate_n_per_s", self.fast_rate_n_per_s)
        _non_negative("fast_hold_s", self.fast_hold_s)


@dataclass(frozen=True)
class SlipFloorConfig:
    """The slip floor (``control_pc.controllers.grip_ceiling.slip_floor_n``): the grasp opens no
    further than the normal force that holds the shear it feels at the lowest friction it may meet,
    times a margin."""

    friction: float = 0.4  # the lowest fingertip-object friction coefficient expected
    margin: float = 1.25
    gain_ticks_per_s_per_n: float = 500.0  # opening rate per newton of grip left over the floor

    def __post_init__(self) -> None:
        _positive("friction", self.friction)
        _positive("gain_ticks_per_s_per_n", self.gain_ticks_per_s_per_n)
        if self.margin < 1:
            raise ValueError(f"margin must be at least 1, got {self.margin!r}")


@dataclass(frozen=True)
class RateAllowanceConfig:
    """The rate allowance (``control_pc.controllers.rate_allowance``): under slow loading the hand
    closes for the shear rate above an allowance that adapts until the rate sits at ``target_n_per_s``,
    instead of for all of it: a ramp of load spends the rate it may have (the paper's 0.25 N/s) before
    it spends grip."""

    target_n_per_s: float = 0.18  # the shear rate a slow load is let to rise at (the paper's limit: 0.25)
    on_n_per_s: float = 0.05  # the allowance adapts while the rate is over this (the settling band)...
    fast_n_per_s: float = 1.0  # ... and under this; a faster rate (a step) clears it for hold_s
    hold_s: float = 1.5
    adapt_s: float = 0.5  # the allowance moves by (target - rate) / adapt_s per second
    decay_s: float = 0.3  # time constant of its fall while the rate is under on_n_per_s

    def __post_init__(self) -> None:
        _positive("target_n_per_s", self.target_n_per_s)
        _non_negative("on_n_per_s", self.on_n_per_s)
        if not self.on_n_per_s < self.target_n_per_s < self.fast_n_per_s:
            raise ValueError(f"rate allowance: on_n_per_s ({self.on_n_per_s:g}) < target_n_per_s"
                             f" ({self.target_n_per_s:g}) < fast_n_per_s ({self.fast_n_per_s:g}) is required")
        _non_negative("hold_s", self.hold_s)
        _positive("adapt_s", self.adapt_s)
        _positive("decay_s", self.decay_s)


@dataclass(frozen=True)
class ForceFeedbackConfig:
    """Experiment 1 (static robot): PID on the rate of change of summed y-shear (Appendix C)."""

    pid: PIDGains = field(default_factory=lambda: PIDGains(kp=110.0, ki=0.05, kd=0.01))
    # the shear rate's window: back to the newest sample at least this old (60 Hz: window_s x 60 samples)
    window_s: float = PAPER_WINDOW_S
    rate: str = "difference"  # the paper's two-point difference, or "least_squares" over the window
    x_weight: float = 0.0  # error = dFy + x_weight * dFx; the paper takes dFx = 0 with the hand upright
    output_scale: float = 1.0  # position rate in ticks/s per unit of PID output
    # not the paper's: the derivative term differentiates the shear rate over this shorter window
    # (seconds) instead of the error's own; None: the error's (the paper's PID)
    derivative_window_s: Optional[float] = None
    # not the paper's: the command closes the hand at most this fast (ticks/s; None: no cap)
    max_closing_rate_ticks_per_s: Optional[float] = None
    # not the paper's: a ceiling on the normal force from the object's crush line (None: none)
    grip_ceiling: Optional[GripCeilingConfig] = None
    # not the paper's: a floor on the normal force from the shear felt and the lowest friction (None: none)
    slip_floor: Optional[SlipFloorConfig] = None
    # not the paper's: under slow loading, close only for the shear rate over an adaptive allowance
    # (None: for all of it)
    rate_allowance: Optional[RateAllowanceConfig] = None

    def __post_init__(self) -> None:
        _positive("window_s", self.window_s)
        _check_rate(self.rate)
        _finite("x_weight", self.x_weight)
        _positive("output_scale", self.output_scale)
        if self.derivative_window_s is not None:
            _positive("derivative_window_s", self.derivative_window_s)
        if self.max_closing_rate_ticks_per_s is not None:
            _positive("max_closing_rate_ticks_per_s", self.max_closing_rate_ticks_per_s)


@dataclass(frozen=True)
class GravityScaledConfig:
    """Experiment 2 (moving robot): two PIDs on the gravity-scaled shear rates (Appendix C).

    The defaults are the paper's: one window of 50 samples at 60 Hz, both PID outputs in ticks/s as
    they are, and no floor; ``configs/gains.yaml`` holds the values used on the simulated rig.
    """

    pid_x: PIDGains = field(default_factory=lambda: PIDGains(kp=300.0, ki=1.0, kd=0.1))
    pid_y: PIDGains = field(default_factory=lambda: PIDGains(kp=110.0, ki=0.05, kd=0.01))
    window_s: float = PAPER_WINDOW_S  # the shear rates' window (both axes: the same fingertips)
    rate: str = "difference"  # the paper's two-point difference, or "least_squares" over the window
    output_scale: float = 1.0  # position rate in ticks/s per unit of PID_y output
    output_scale_x: float = 1.0  # ... and per unit of PID_x output
    # true: the command never opens past the position the pair started from (the gentle grasp, the
    # lightest grasp that holds the empty object); false: only the hand's limits bound it (the paper)
    floor_at_start: bool = False
    gravity_scaling: bool = True  # false: S_x = S_y = 1 (the baseline that shows why it is there)
    # not the paper's: the command closes the hand at most this fast (ticks/s; None: no cap)
    max_closing_rate_ticks_per_s: Optional[float] = None
    # not the paper's: a ceiling on the normal force from the object's crush line (None: none)
    grip_ceiling: Optional[GripCeilingConfig] = None
    # not the paper's: a floor on the normal force from the shear felt and the lowest friction (None: none)
    slip_floor: Optional[SlipFloorConfig] = None

    def __post_init__(self) -> None:
        _positive("window_s", self.window_s)
        _check_rate(self.rate)
        _positive("output_scale", self.output_scale)
        _positive("output_scale_x", self.output_scale_x)
        if self.max_closing_rate_ticks_per_s is not None:
            _positive("max_closing_rate_ticks_per_s", self.max_closing_rate_ticks_per_s)


@dataclass(frozen=True)
class LeaderFollowerConfig:
    """Experiment 3: v_i = k0_i |F_i| F_i / F_max_i (Appendix C), in the paper's mm/s, scaled to m/s."""

    k0: tuple[float, float, float] = (500.0, 500.0, 1500.0)  # paper units: mm/s at F = F_max
    f_max_n: tuple[float, float, float] = (20.0, 20.0, 60.0)  # F_x,max, F_y,max, F_z,max
    deadband_n: float = 0.2  # |F| below this gives no motion on that axis
    velocity_unit_m_s: float = 0.001  # one paper velocity unit (mm/s) in m/s
    max_speed_m_s: float = 0.25  # the velocity vector's norm is clamped to this
    axis_signs: tuple[float, float, float] = (1.0, 1.0, 1.0)  # flip an axis if the sensors read it reversed
    subtract_shear_baseline: bool = True  # also zero Fx, Fy at the start (the held object's weight)
    # "force_modulated": the paper's k(F) = k0 |F| / F_max; "constant": k = k0 / F_max x 1 N (the same
    # speed at 1 N) and the same deadband, the baseline that shows why k(F) is there
    gain_law: str = "force_modulated"

    def __post_init__(self) -> None:
        for i in range(3):
            _positive(f"k0[{i}]", self.k0[i])
            _positive(f"f_max_n[{i}]", self.f_max_n[i])
            if self.axis_signs[i] not in (1.0, -1.0):
                raise ValueError(f"axis_signs[{i}] must be 1 or -1, got {self.axis_signs[i]!r}")
        _non_negative("deadband_n", self.deadband_n)
        if self.gain_law not in ("force_modulated", "constant"):
            raise ValueError(f"gain_law must be 'force_modulated' or 'constant', got {self.gain_law!r}")
        _positive("velocity_unit_m_s", self.velocity_unit_m_s)
        _positive("max_speed_m_s", self.max_speed_m_s)


@dataclass(frozen=True)
class ControlGains:
    """Every controller's parameters; the defaults are the paper's (Appendix C table)."""

    gentle: GentleGraspConfig = field(default_factory=GentleGraspConfig)
    force_feedback: ForceFeedbackConfig = field(default_factory=ForceFeedbackConfig)
    gravity_scaled: GravityScaledConfig = field(default_factory=GravityScaledConfig)
    leader_follower: LeaderFollowerConfig = field(default_factory=LeaderFollowerConfig)
    description: str = ""


def load_gains(path: Optional[Union[str, os.PathLike]] = None,
               overrides: Optional[dict] = None) -> ControlGains:
    """Read and validate a gains YAML file (default ``default_gains_path()``); keys left out keep the
    paper's defaults.

    ``overrides`` is merged over the file: either nested (``{"force_feedback": {"pid": {"kp": 120}}}``)
    or with dotted keys (``{"force_feedback.pid.kp": 120}``).
    """
    path = Path(path) if path is not None else default_gains_path()
    where = f"gains config {path}"
    raw = read_yaml_mapping(path, "gains config", empty_ok=True)
    if overrides:
        raw = merge(raw, _expand_dotted(overrides, where))
        where = f"{where} (with overrides)"
    for section in ("force_feedback", "gravity_scaled"):
        if isinstance(raw.get(section), dict) and "window" in raw[section]:
            n = raw[section]["window"]
            hint = (f"; {n} samples at {CAMERA_RATE_HZ:g} Hz is window_s: {n / CAMERA_RATE_HZ:.5g}"
                    if isinstance(n, (int, float)) and not isinstance(n, bool) else "")
            raise ConfigError(f"{where}: key '{section}.window' (samples) is not a gains key: the window"
                              f" is '{section}.window_s', in seconds{hint}")
    return build(ControlGains, raw, where)


def gains_from_run(raw: dict, where: str) -> ControlGains:
    """The gains a run folder's ``config.json`` recorded. A run whose gains held the window in
    samples too (``window`` beside ``window_s``) ran on ``window_s``; with ``window_s`` null it ran
    on ``window`` samples of the camera's 60 Hz."""
    raw = dict(raw)
    for section in ("force_feedback", "gravity_scaled"):
        if isinstance(raw.get(section), dict) and "window" in raw[section]:
            part = dict(raw[section])
            window = part.pop("window")
            if part.get("window_s") is None and isinstance(window, (int, float)):
                part["window_s"] = window / CAMERA_RATE_HZ
            raw[section] = part
    return build(ControlGains, raw, where)


def _expand_dotted(overrides: dict, where: str) -> dict:
    out: dict = {}
    for key, value in overrides.items():
        if isinstance(value, dict):
            value = _expand_dotted(value, where)
        parts = str(key).split(".")
        holder = out
        for part in parts[:-1]:
            holder = holder.setdefault(part, {})
            if not isinstance(holder, dict):
                raise ConfigError(f"{where}: override '{key}' goes below a value that is not a mapping")
        if isinstance(value, dict) and isinstance(holder.get(parts[-1]), dict):
            holder[parts[-1]] = merge(holder[parts[-1]], value)
        else:
            holder[parts[-1]] = value
    return out
