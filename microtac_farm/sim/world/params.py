"""Parameters of the simulated world (every number has a unit): the defaults below, and a YAML file of
overrides where one is given (``farm world --config FILE``, ``farm run --rig lockstep --world-config FILE``).

The values are chosen so the world shows what the paper reports of the real rig: the gentle grasp
slips after about 20 g of rice, a constant grasp of about 2 N crushes the empty cup, a full cup
(300 g) survives about 9 N, and holding 300 g needs more than the empty cup can take. Why each
number is what it is: ``docs/world.md``.

Example::

    params = load_world_params(overrides={"cup": {"friction": 0.7}})   # or load_world_params("my_world.yaml")
    params.cup.crush_force_n(0.3)   # 9.0
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Optional, Union

from microtac_farm import FINGERS
from microtac_farm.common.config import build, merge, read_yaml_mapping


def _per_finger(values: dict, what: str) -> dict:
    missing = sorted(set(FINGERS) - set(values))
    if missing:
        raise ValueError(f"{what} needs a value for every finger; missing {missing}")
    return {f: float(values[f]) for f in FINGERS}


@dataclass(frozen=True)
class HandParams:
    """The single-motor SoftHand: motor lag, the synergy (pinky first), elastic joints."""

    limits_ticks: tuple[int, int] = (0, 19000)
    motor_time_constant_s: float = 0.06  # first-order lag of the motor to its reference
    motor_max_speed_ticks_per_s: float = 16000.0  # fully open to closed in about 1.2 s
    # motor position at which each fingertip first touches the nominal cup (the synergy closes the
    # little finger first, the index last; the thumb comes from the other side)
    contact_ticks: dict = field(default_factory=lambda: {
        "thumb": 7200.0, "index": 7200.0, "middle": 7190.0, "ring": 7175.0, "little": 7160.0})
    # fingertip travel towards the object per motor tick once past contact (tendon and synergy)
    travel_mm_per_tick: dict = field(default_factory=lambda: {
        "thumb": 0.036, "index": 0.028, "middle": 0.030, "ring": 0.030, "little": 0.028})
    joint_stiffness_n_per_mm: float = 0.30  # the elastic, dislocatable finger joints (in series)
    # the firmware's position loop under load: the grasp force pushes the motor back by this much,
    # and the loop's integral wins it back over ``servo_integral_time_s`` (so the motor keeps
    # creeping after a load change, while the cup and skin relax)
    servo_droop_ticks_per_n: float = 10.0
    servo_integral_time_s: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "contact_ticks", _per_finger(self.contact_ticks, "hand.contact_ticks"))
        object.__setattr__(self, "travel_mm_per_tick",
                           _per_finger(self.travel_mm_per_tick, "hand.travel_mm_per_tick"))
        lo, hi = self.limits_ticks
        if not 0 <= lo < hi:
            raise ValueError(f"hand.limits_ticks {list(self.limits_ticks)} must be [open, closed],"
                             " open < closed")
        if self.motor_time_constant_s <= 0 or self.motor_max_speed_ticks_per_s <= 0:
            raise ValueError("hand motor time constant and max speed must be positive")
        if self.joint_stiffness_n_per_mm <= 0:
            raise ValueError("hand.joint_stiffness_n_per_mm must be positive")


@dataclass(frozen=True)
class SkinParams:
    """The fingertip dome against the object: the twin's contact model, with the object's friction."""

    radius_mm: float = 10.5
    normal_stiffness_n_per_mm15: float = 1.5
    tangential_stiffness_n_per_mm: float = 1.7  # at 2 mm depth
    damping_ratio: float = 0.6  # of the object's tangential motion on the fingertips


@dataclass(frozen=True)
class CupParams:
    """A paper cup: light, compliant, viscoelastic, crushed (for good) above a force that grows with
    its fill (the rice pushes the wall back out)."""

    mass_kg: float = 0.010
    capacity_kg: float = 0.300  # of rice: the paper's largest fill reaches the brim
    friction: float = 0.60  # fingertip silicone on paper
    wall_stiffness_n_per_mm: float = 1.2  # elastic part, per contact
    relax_stiffness_n_per_mm: float = 1.5  # the Maxwell branch that relaxes
    relax_time_s: float = 0.8  # viscoelastic relaxation of wall and skin
    crush_empty_n: float = 1.8  # summed normal force that buckles the empty cup
    crush_full_n: float = 9.0  # ... and the full cup
    drop_slip_mm: float = 30.0  # the cup has slid out of the fingertips
    # the cup widens towards its rim: sliding down through the grasp wedges it in (and sliding
    # towards its rim, upside down, loosens it): the wall's own taper
    taper_deg: float = 6.0
    # and the squeeze pushes it towards its rim: tan(wedge) of the summed normal force carries part
    # of the weight. The wedge the fingertips press on is steeper than the wall: each fingertip
    # sits in the dent it presses into the paper, whose lower lip takes load (docs/world.md)
    wedge_angle_deg: float = 12.0
    pour_angle_full_deg: float = 35.0  # tilt at which rice starts to pour out of a full cup
    pour_angle_empty_deg: float = 100.0  # ... and of an almost empty one
    # past the pour angle, the rice the tilted cup can no longer hold (the fill whose pour angle is
    # the tilt, less the fill) runs out over this long: a granular avalanche over the rim, grains
    # flowing across a 70 mm cup at a few tenths of a metre per second, the same flow that moves the
    # centre of mass (slosh_time_s). (0.25 s is 18 g/s per degree past the pour angle.)
    pour_time_s: float = 0.25
    com_offset_full_mm: float = 25.0  # how far the rice's centre of mass moves towards the lip
    slosh_time_s: float = 0.25  # lag of the rice's centre of mass behind the cup's tilt
    impact_speed_m_s: float = 0.8  # speed of rice landing in the cup (its momentum loads the cup)
    # a poured stream builds up and thins out over this long at each end (half-cosines; at most half
    # the pour, so a pour "as quickly as possible" is one smooth rise and fall)
    pour_edge_s: float = 0.5

    def crush_force_n(self, rice_kg: float) -> float:
        fill = min(max(rice_kg / self.capacity_kg, 0.0), 1.0)
        return self.crush_empty_n + (self.crush_full_n - self.crush_empty_n) * fill

    def pour_angle_deg(self, rice_kg: float) -> float:
        fill = min(max(rice_kg / self.capacity_kg, 0.0), 1.0)
        return self.pour_angle_empty_deg + (self.pour_angle_full_deg - self.pour_angle_empty_deg) * fill

    def excess_rice_kg(self, rice_kg: float, tilt_deg: float) -> float:
        """The rice beyond what the cup holds at ``tilt_deg`` (0 below the pour angle): the pour angle
        falls linearly with the fill, so the cup holds the fill whose pour angle is the tilt."""
        over = tilt_deg - self.pour_angle_deg(rice_kg)
        if over <= 0 or rice_kg <= 0:
            return 0.0
        deg_per_kg = (self.pour_angle_empty_deg - self.pour_angle_full_deg) / self.capacity_kg
        return min(over / deg_per_kg, rice_kg)

    def __post_init__(self) -> None:
        for name in ("mass_kg", "capacity_kg", "friction", "wall_stiffness_n_per_mm",
                     "relax_stiffness_n_per_mm", "relax_time_s", "crush_empty_n", "crush_full_n",
                     "pour_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"cup.{name} must be positive, got {getattr(self, name)}")
        if self.crush_full_n < self.crush_empty_n:
            raise ValueError("cup.crush_full_n must be at least cup.crush_empty_n")
        if not self.pour_angle_empty_deg > self.pour_angle_full_deg:
            raise ValueError("cup.pour_angle_empty_deg must exceed cup.pour_angle_full_deg")


@dataclass(frozen=True)
class BarParams:
    """The sensorised 40 x 40 x 170 mm bar of experiment 3 (an ATI Mini40 inside): stiff, never crushed."""

    mass_kg: float = 0.180
    size_mm: tuple[float, float, float] = (40.0, 40.0, 170.0)
    friction: float = 0.9
    wall_stiffness_n_per_mm: float = 20.0
    ft_noise_n: float = 0.02  # the FT sensor's noise (1 sigma)


@dataclass(frozen=True)
class LeaderParams:
    """The human leader of experiment 3: pushes the bar towards each waypoint with up to
    ``max_force_n``, easing off in proportion within ``approach_mm`` of it (and damping the motion),
    holds still there, and lets go at the end."""

    waypoints_mm: list = field(default_factory=lambda: [
        [0, 0, 0], [100, 0, 0], [0, 0, 0], [0, 100, 0], [0, 0, 0], [0, 0, 100], [0, 0, 0]])
    approach_mm: float = 20.0
    damping_n_s_per_m: float = 8.0
    max_force_n: float = 3.0
    dwell_s: float = 1.5  # time the leader holds still at a waypoint
    reach_mm: float = 8.0  # a waypoint counts as reached within this distance
    tremor_n: float = 0.03  # small random force of a human hand (1 sigma)


@dataclass(frozen=True)
class ArmParams:
    """The UR5 as the world sees it: start pose (the hand upright, thumb up), limits."""

    start_position_m: tuple[float, float, float] = (0.4, 0.0, 0.3)
    start_euler_sxyz_deg: tuple[float, float, float] = (90.0, 0.0, 0.0)  # grasp frame upright
    max_speed_m_s: float = 0.25
    max_angular_rad_s: float = 1.0
    max_acceleration_m_s2: float = 1.5
    max_angular_acceleration_rad_s2: float = 4.0


@dataclass(frozen=True)
class WorldParams:
    seed: int = 0
    step_s: float = 0.001  # the integration step (sub-steps of each advance); exp1 at 0.5 ms agrees to 1%
    gravity_m_s2: float = 9.81
    obj: str = "cup"  # cup | bar
    hand: HandParams = field(default_factory=HandParams)
    skin: SkinParams = field(default_factory=SkinParams)
    cup: CupParams = field(default_factory=CupParams)
    bar: BarParams = field(default_factory=BarParams)
    leader: LeaderParams = field(default_factory=LeaderParams)
    arm: ArmParams = field(default_factory=ArmParams)
    # each fingertip's tilt against the object surface (alpha, beta in degrees): fingers curl round
    surface_tilt_deg: dict = field(default_factory=lambda: {
        "thumb": (0.0, 3.0), "index": (2.0, -3.0), "middle": (0.0, -2.0), "ring": (-2.0, -2.0),
        "little": (-4.0, -3.0)})
    # where each fingertip touches the object, in the grasp plane (x, y) in mm (for torques)
    contact_xy_mm: dict = field(default_factory=lambda: {
        "thumb": (0.0, 10.0), "index": (0.0, 15.0), "middle": (0.0, 0.0), "ring": (0.0, -15.0),
        "little": (0.0, -28.0)})
    # trial-to-trial variation drawn from the seed (one cup is not the next): relative spread (1 sigma)
    # of the object's friction and mass
    friction_spread: float = 0.05
    mass_spread: float = 0.05

    def __post_init__(self) -> None:
        if self.obj not in ("cup", "bar"):
            raise ValueError(f"obj must be 'cup' or 'bar', got {self.obj!r}")
        if not 0 < self.step_s <= 0.002:
            raise ValueError(f"step_s {self.step_s} must be in (0, 0.002] s for a stable integration")


def load_world_params(path: Optional[Union[str, os.PathLike]] = None,
                      overrides: Optional[dict] = None) -> WorldParams:
    """The defaults, with the YAML file at ``path`` (if given) and then ``overrides`` merged over them."""
    raw = read_yaml_mapping(path, "world config", empty_ok=True) if path is not None else {}
    where = f"world config {path}" if path is not None else "world defaults"
    return build(WorldParams, merge(raw, overrides or {}), where)
