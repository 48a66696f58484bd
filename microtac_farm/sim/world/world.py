"""The simulated world: the SoftHand, its five fingertip contacts, a paper cup with rice (or the
sensorised bar and a human leader), and the UR5 that sets the grasp frame's pose against gravity.

Pure logic in simulated time: ``advance(dt)`` integrates it (sub-steps of ``params.step_s``, on
plain floats: ``microtac_farm.sim.world.physics``), the
mock adapters command it, and ``contact(finger)`` gives each fingertip's solved twin contact, which is
what that fingertip's frame is rendered from. Deterministic under ``params.seed``.

Frames and signs. The grasp frame is the arm's tool frame (R, base from grasp). The summed shear is
measured along x' = R (1, 0, 0) and y' = R (0, -1, 0), the paper's axes (upright: y' points down,
so the cup's weight gives positive Fy); every fingertip's shear axes are taken as these (the paper's
grasp-frame assumption). n' = R (0, 0, 1) points from the thumb to the fingers; a load along n'
presses the object into the fingers. Fingertip normal forces are positive when pressing.

Example::

    world = World(WorldParams())
    world.command_hand(7600)
    world.advance(1.0)
    world.remove_support()
    world.add_rice(0.1, duration_s=0.3)
    world.advance(2.0)
    world.truth()["dropped"], world.contact("index").fz_n
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.spatial.transform import Rotation

from microtac_farm import FINGERS
from microtac_farm.sim.twin.contact import Contact, ContactParams, ContactPose, solve_contact
from microtac_farm.sim.world import quaternion
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.physics import (
    NormalLaw,
    balance_normal_floats,
    hertz_depth_mm,
    mindlin_floats,
    np_sum,
    slip_distance_floats,
)

FINGERS_NOT_THUMB = tuple(f for f in FINGERS if f != "thumb")
_Y_SENSE = np.array([0.0, -1.0, 0.0])


@dataclass
class RiceInput:
    """One pour: ``mass_kg`` over ``duration_s`` from ``start_s``. A person's stream builds up and
    tails off: the flow rises and falls along half-cosines over ``edge_s`` at each end (at most half
    the pour, so a quick pour is a raised cosine) and is level in between; it integrates to the mass."""

    start_s: float
    duration_s: float
    mass_kg: float
    edge_s: float = 0.0

    def rate_kg_per_s(self, t: float) -> float:
        d = self.duration_s
        if d <= 0 or not self.start_s <= t < self.start_s + d:
            return 0.0
        e = min(max(self.edge_s, 0.0), d / 2.0)
        level = self.mass_kg / (d - e)  # the two half-cosine edges carry e * level between them
        x = t - self.start_s
        if e > 0 and x < e:
            return level * 0.5 * (1.0 - math.cos(math.pi * x / e))
        if e > 0 and x > d - e:
            return level * 0.5 * (1.0 - math.cos(math.pi * (d - x) / e))
        return level


@dataclass
class ArmState:
    position_m: np.ndarray
    quat: tuple  # the tool's orientation, (x, y, z, w): ``quaternion``, SciPy's to the bit
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(6))  # base frame, m/s and rad/s
    velocity_command: np.ndarray = field(default_factory=lambda: np.zeros(6))
    command_until_s: float = 0.0  # a speed command lapses (as the UR's does) unless renewed
    acceleration: float = 0.5
    move_target: Optional[tuple] = None  # (position, quat, speed m/s, angular speed rad/s)
    fault: str = ""

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_quat(self.quat)

    def rotvec(self) -> list:
        return [float(v) for v in quaternion.as_rotvec(self.quat)]


class World:
    def __init__(self, params: Optional[WorldParams] = None):
        self.params = p = params or WorldParams()
        self.rng = np.random.default_rng(p.seed)
        self.time_s = 0.0
        obj = p.cup if p.obj == "cup" else p.bar
        # this trial's object: its friction and mass vary a little from the nominal, by the seed
        self.friction = obj.friction * float(np.clip(1 + p.friction_spread * self.rng.normal(), 0.7, 1.3))
        self.object_mass_kg = obj.mass_kg * float(np.clip(1 + p.mass_spread * self.rng.normal(), 0.7, 1.3))
        self.law = NormalLaw(p.hand.joint_stiffness_n_per_mm, p.skin.normal_stiffness_n_per_mm15,
                             obj.wall_stiffness_n_per_mm)
        self.contact_params = ContactParams(radius_mm=p.skin.radius_mm,
                                            normal_stiffness_n_per_mm15=p.skin.normal_stiffness_n_per_mm15,
                                            tangential_stiffness_n_per_mm=p.skin.tangential_stiffness_n_per_mm,
                                            friction_coefficient=self.friction)
        self.r_mm = np.array([p.contact_xy_mm[f] for f in FINGERS], dtype=float)
        # constants of every step, worked out once (the world steps at 1 kHz, in real time too)
        self._perp_mm = np.stack([-self.r_mm[:, 1], self.r_mm[:, 0]], axis=1)  # r rotated by 90 deg
        self._r2_mm2 = (self.r_mm**2).sum(1)
        self._perp_list = [tuple(v) for v in self._perp_mm.tolist()]
        self._r2_list = self._r2_mm2.tolist()
        self._i_thumb = FINGERS.index("thumb")
        self._i_fingers = [i for i in range(len(FINGERS)) if i != self._i_thumb]
        self._travel_per_tick = [p.hand.travel_mm_per_tick[f] for f in FINGERS]
        self._contact_ticks = [p.hand.contact_ticks[f] for f in FINGERS]
        self._gravity = np.array([0.0, 0.0, -p.gravity_m_s2])
        self._tilt_of: Optional[tuple] = None  # (rotation, its tilt in degrees, gravity along x')
        self._tan_taper = float(np.tan(np.radians(p.cup.taper_deg)))
        self._tan_wedge = float(np.tan(np.radians(p.cup.wedge_angle_deg)))
        self._axes_of: Optional[tuple] = None  # (rotation, its grasp axes)
        # hand
        self.hand_command_ticks = float(p.hand.limits_ticks[0])
        self.hand_position_ticks = float(p.hand.limits_ticks[0])
        self.hand_active = True
        self.servo_integral_ticks = 0.0
        # object
        self.rice_kg = 0.0
        self.rice_inputs: list[RiceInput] = []
        self.poured_out_kg = 0.0
        self.supported = True  # on its stand (or in the leader's hand) until the grasp takes it
        self.dropped = False
        self.drop_time_s: Optional[float] = None
        self.crushed = False
        self.crush_time_s: Optional[float] = None
        self.max_grasp_force_n = 0.0
        self.dent_mm = 0.0  # permanent, shared by the contacts
        self.relax_mm = np.zeros(len(FINGERS))  # Maxwell-branch creep per contact
        self.shift_mm = 0.0  # normal, towards the fingers
        self.disp_mm = np.zeros(2)  # tangential displacement of the object in the grasp plane
        self.vel_mm_s = np.zeros(2)
        self.angle_rad = 0.0  # rotation of the object about n' in the grasp
        self.ang_vel = 0.0
        self.anchors_mm = np.zeros((len(FINGERS), 2))
        self.slid_mm = 0.0  # how far the object has moved in the grasp since the support went
        self.gross_slip_mm = 0.0  # how far the surface has slid over the skins (mean over contacts)
        self.slip_onset_kg: Optional[float] = None  # rice in the cup when gross slip first passed 0.2 mm
        self.com_mm = np.zeros(2)  # the rice's centre of mass, in the grasp plane
        self.fz_n = np.zeros(len(FINGERS))
        self.shear_force_n = np.zeros((len(FINGERS), 2))
        self.load_n = np.zeros(3)
        # arm
        a = p.arm
        self.arm = ArmState(np.array(a.start_position_m, dtype=float), tuple(
            Rotation.from_euler("xyz", a.start_euler_sxyz_deg, degrees=True).as_quat().tolist()))
        # leader (experiment 3)
        self.leader_active = False
        self.leader_waypoints: list = []
        self.leader_index = 0
        self.leader_origin_m = None
        self.leader_dwell_until: Optional[float] = None
        self.leader_released_s: Optional[float] = None
        self.leader_force_n = np.zeros(3)  # base frame
        self.reached: list[tuple[int, float]] = []
        self._contacts: Optional[dict] = None
        self._contact_state: Optional[tuple] = None  # (depths, shears) of the contacts after a step

    # ---- commands ---------------------------------------------------------------------------
    def command_hand(self, position_ticks: float) -> int:
        lo, hi = self.params.hand.limits_ticks
        self.hand_command_ticks = float(min(max(position_ticks, lo), hi))
        return int(round(self.hand_command_ticks))

    def activate_hand(self, on: bool = True) -> None:
        self.hand_active = on
        if on:
            self.hand_command_ticks = self.hand_position_ticks

    def remove_support(self) -> None:
        self.supported = False

    def add_rice(self, mass_kg: float, duration_s: float = 0.3, start_s: Optional[float] = None) -> None:
        """Pour ``mass_kg`` of rice into the cup over ``duration_s`` (a step when short, a ramp when long)."""
        if mass_kg < 0:
            raise ValueError(f"rice mass must be >= 0, got {mass_kg}")
        start = self.time_s if start_s is None else start_s
        self.rice_inputs.append(RiceInput(start, max(duration_s, 1e-3), mass_kg,
                                          self.params.cup.pour_edge_s))

    def command_arm_velocity(self, velocity: Sequence[float], acceleration: float = 0.5,
                             time_s: float = 0.0) -> None:
        a = self.params.arm
        v = np.asarray(velocity, dtype=float)[:6]
        lin, ang = np.linalg.norm(v[:3]), np.linalg.norm(v[3:])
        if lin > a.max_speed_m_s:
            v[:3] *= a.max_speed_m_s / lin
        if ang > a.max_angular_rad_s:
            v[3:] *= a.max_angular_rad_s / ang
        self.arm.velocity_command = v
        self.arm.acceleration = min(max(acceleration, 1e-3), a.max_acceleration_m_s2)
        self.arm.command_until_s = self.time_s + (time_s if time_s > 0 else 0.1)
        self.arm.move_target = None

    def command_arm_pose(self, position_m: Sequence[float], rotation: Rotation, speed_m_s: float = 0.1,
                         angular_speed_rad_s: float = 0.5) -> None:
        a = self.params.arm
        self.arm.move_target = (np.asarray(position_m, dtype=float), tuple(rotation.as_quat().tolist()),
                                min(speed_m_s, a.max_speed_m_s),
                                min(angular_speed_rad_s, a.max_angular_rad_s))
        self.arm.velocity_command = np.zeros(6)

    def stop_arm(self) -> None:
        self.arm.velocity_command = np.zeros(6)
        self.arm.move_target = None

    def arm_moving(self) -> bool:
        return self.arm.move_target is not None or bool(np.any(np.abs(self.arm.velocity) > 1e-6))

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        """The leader takes the bar and guides it through ``waypoints_mm`` (base frame, from where
        the bar is now; the parameters' path by default)."""
        path = waypoints_mm or self.params.leader.waypoints_mm
        self.leader_waypoints = [[float(v) for v in w] for w in path]
        self.leader_active = True
        self.leader_index = 1
        self.leader_origin_m = self.arm.position_m.copy()
        self.supported = False

    # ---- state ------------------------------------------------------------------------------
    @property
    def mass_kg(self) -> float:
        return self.object_mass_kg + self.rice_kg

    def grasp_axes(self) -> np.ndarray:
        """Rows x', y', n' (base frame) along which the grasp frame's forces are measured."""
        rotation = self.arm.quat
        if self._axes_of is None or self._axes_of[0] is not rotation:  # the arm turned
            m = np.array(quaternion.as_matrix(rotation))
            self._axes_of = (rotation, np.stack([m[:, 0], m @ _Y_SENSE, m[:, 2]]))
        return self._axes_of[1].copy()

    def tilt_deg(self) -> float:
        """The cup's tilt from upright: the angle between gravity and y' (the paper's theta_y)."""
        return self._tilt()[0]

    def _tilt(self) -> tuple[float, float]:
        """(tilt in degrees, gravity's share along x'), worked out again only when the arm turned."""
        rotation = self.arm.quat
        if self._tilt_of is None or self._tilt_of[0] is not rotation:
            axes = self.grasp_axes()
            y = axes[1]
            tilt = float(np.degrees(np.arccos(np.clip(-y[2], -1.0, 1.0))))
            self._tilt_of = (rotation, tilt, float((axes[:2] @ np.array([0.0, 0.0, -1.0]))[0]))
        return self._tilt_of[1], self._tilt_of[2]

    def grasp_force_n(self) -> float:
        return float(self.fz_n.sum())

    # ---- integration ------------------------------------------------------------------------
    def advance(self, dt_s: float) -> None:
        """Integrate ``dt_s`` seconds of simulated time in steps of ``params.step_s``."""
        n = max(1, int(round(dt_s / self.params.step_s)))
        h = dt_s / n
        for _ in range(n):
            self._step(h)
        self._contacts = None
        if not (self.supported or self.dropped):  # report the forces of the state reached
            fz = self.fz_n.tolist()
            s_star = slip_distance_floats(fz, self._depths(fz), self.friction,
                                          self.params.skin.tangential_stiffness_n_per_mm)
            forces = mindlin_floats(self._shear_mm().tolist(), fz, s_star, self.friction)
            self.shear_force_n = np.array(forces)

    def _depths(self, fz: list) -> list:
        """``hertz_depth_mm`` of each contact's force, on plain floats."""
        k_n = self.params.skin.normal_stiffness_n_per_mm15
        return [(max(f, 0.0) / k_n) ** (2.0 / 3.0) for f in fz]

    def _step(self, h: float) -> None:
        self.time_s += h
        self._step_rice(h)
        self._step_motor(h)
        self._step_arm(h)
        self._step_leader(h)
        self._step_normal(h)
        self._step_tangential(h)

    def _step_rice(self, h: float) -> None:
        if self.params.obj != "cup":
            return
        cup = self.params.cup
        rate = sum(r.rate_kg_per_s(self.time_s) for r in self.rice_inputs)
        room = max(cup.capacity_kg - self.rice_kg, 0.0)
        added = min(rate * h, room)
        self.rice_kg += added
        self._inflow_kg_per_s = added / h
        tilt, g_x = self._tilt()
        excess = cup.excess_rice_kg(self.rice_kg, tilt)
        if excess > 0 and not self.dropped:  # what the tilted cup cannot hold runs out over pour_time_s
            out = min(excess * min(h / cup.pour_time_s, 1.0), self.rice_kg)
            self.rice_kg -= out
            self.poured_out_kg += out
        # the rice's centre of mass runs to the low side of the grasp plane, lagging the tilt
        fill = self.rice_kg / cup.capacity_kg
        gain = min(h / cup.slosh_time_s, 1.0)
        com = self.com_mm
        x, y = float(com[0]), float(com[1])
        com[0] = x + (cup.com_offset_full_mm * fill * g_x - x) * gain
        com[1] = y + (0.0 - y) * gain

    def _step_motor(self, h: float) -> None:
        hp = self.params.hand
        if not self.hand_active:
            return
        droop = hp.servo_droop_ticks_per_n * self.grasp_force_n()
        err = self.hand_command_ticks - droop + self.servo_integral_ticks - self.hand_position_ticks
        # the integral action wins the droop back (it tracks the droop, so it cannot wind up)
        gain = min(h / hp.servo_integral_time_s, 1.0)
        self.servo_integral_ticks += (droop - self.servo_integral_ticks) * gain
        rate = min(max(err / hp.motor_time_constant_s, -hp.motor_max_speed_ticks_per_s),
                   hp.motor_max_speed_ticks_per_s)
        self.hand_position_ticks += rate * h

    def _step_arm(self, h: float) -> None:
        """Speed commands (lapsing unless renewed) and pose moves, under the arm's acceleration limits."""
        arm, a = self.arm, self.params.arm
        acc_lin, acc_ang = a.max_acceleration_m_s2, a.max_angular_acceleration_rad_s2
        if arm.move_target is not None:
            desired = self._move_velocity(h)
            if desired is None:
                return
        elif self.time_s < arm.command_until_s:
            desired = arm.velocity_command
            acc_lin = arm.acceleration
        else:
            desired = None  # the command lapsed: brake
        if desired is None or not desired.any():
            if not arm.velocity.any():  # at rest and told to stay: nothing moves
                self._arm_acc = np.zeros(3)
                return
            desired = np.zeros(6)
        dv = desired - arm.velocity
        dv[:3] = _limit(dv[:3], acc_lin * h)
        dv[3:] = _limit(dv[3:], acc_ang * h)
        self._arm_acc = dv[:3] / h
        arm.velocity = arm.velocity + dv
        arm.position_m = arm.position_m + arm.velocity[:3] * h
        if np.any(arm.velocity[3:]):
            arm.quat = quaternion.compose(quaternion.from_rotvec((arm.velocity[3:] * h).tolist()), arm.quat)

    def _move_velocity(self, h: float) -> Optional[np.ndarray]:
        """The velocity towards a pose target: both parts arrive together and brake into it; None
        (and the arm put on the target) once it is there."""
        arm, a = self.arm, self.params.arm
        pos, rot, speed, ang_speed = arm.move_target
        dpos = pos - arm.position_m
        drot = np.array(quaternion.as_rotvec(quaternion.compose(rot, quaternion.inv(arm.quat))))
        dist, ang = float(np.linalg.norm(dpos)), float(np.linalg.norm(drot))
        t = max(dist / max(speed, 1e-9), ang / max(ang_speed, 1e-9))
        if t <= h or (dist < 1e-6 and ang < 1e-6):
            arm.position_m, arm.quat = pos.copy(), rot
            arm.move_target, arm.velocity = None, np.zeros(6)
            self._arm_acc = np.zeros(3)
            return None
        brake = 1.0
        if dist > 1e-6:
            brake = min(brake, np.sqrt(2 * a.max_acceleration_m_s2 * dist) / speed)
        if ang > 1e-6:
            brake = min(brake, np.sqrt(2 * a.max_angular_acceleration_rad_s2 * ang) / ang_speed)
        return np.concatenate([dpos / t, drot / t]) * max(brake, 0.02)

    def _step_leader(self, h: float) -> None:
        lp = self.params.leader
        if not self.leader_active or self.leader_origin_m is None:
            self.leader_force_n = np.zeros(3)
            return
        if self.leader_index >= len(self.leader_waypoints):
            self.leader_force_n = np.zeros(3)  # let go
            if self.leader_released_s is None:
                self.leader_released_s = self.time_s
            return
        waypoint = np.asarray(self.leader_waypoints[self.leader_index], dtype=float)
        target = self.leader_origin_m + waypoint / 1000.0
        err = target - self.arm.position_m
        dist_mm = float(np.linalg.norm(err)) * 1000.0
        push = lp.max_force_n * min(1.0, dist_mm / lp.approach_mm) * err / max(np.linalg.norm(err), 1e-9)
        force = _limit(push - lp.damping_n_s_per_m * self.arm.velocity[:3], lp.max_force_n)
        force = force + self.rng.normal(0.0, lp.tremor_n, 3)
        if np.linalg.norm(err) * 1000.0 < lp.reach_mm:
            if self.leader_dwell_until is None:
                self.leader_dwell_until = self.time_s + lp.dwell_s
                self.reached.append((self.leader_index, self.time_s))
            force = self.rng.normal(0.0, lp.tremor_n, 3)  # holding still, hands resting on the bar
            if self.time_s >= self.leader_dwell_until:
                self.leader_index += 1
                self.leader_dwell_until = None
        self.leader_force_n = force

    def _external_load(self) -> np.ndarray:
        """The load on the object (N) along x', y', n': gravity, the arm's acceleration, the rice
        landing in it, the leader's pull."""
        acc = getattr(self, "_arm_acc", np.zeros(3))
        force = self.mass_kg * (self._gravity - acc) + self.leader_force_n
        inflow = getattr(self, "_inflow_kg_per_s", 0.0)
        if inflow > 0:
            force = force + inflow * self.params.cup.impact_speed_m_s * np.array([0.0, 0.0, -1.0])
        return self.grasp_axes() @ force

    def _step_normal(self, h: float) -> None:
        p = self.params
        q = self.hand_position_ticks
        dent = self.dent_mm
        travel = [k * (q - c) - r - dent
                  for k, c, r in zip(self._travel_per_tick, self._contact_ticks, self.relax_mm.tolist())]
        if p.obj == "cup" and not self.supported:
            wedge = float(self.disp_mm[1]) * self._tan_taper
            travel = [t + wedge for t in travel]
        self.load_n = load = self._external_load()
        if self.dropped:
            self.fz_n[:] = 0.0
            return
        normal_load = 0.0 if self.supported else float(load[2])
        i_thumb = self._i_thumb
        s, ff, ft = balance_normal_floats(self.law, [travel[i] for i in self._i_fingers], travel[i_thumb],
                                          normal_load, self.shift_mm)
        self.shift_mm = s
        fz = [0.0] * len(FINGERS)
        for i, f in zip(self._i_fingers, ff):
            fz[i] = f
        fz[i_thumb] = ft
        self.fz_n = np.array(fz)
        total = np_sum(fz)
        self.max_grasp_force_n = max(self.max_grasp_force_n, total)
        # viscoelastic relaxation: each wall creeps towards F / k_relax
        obj = p.cup if p.obj == "cup" else None
        if obj is not None:
            gain = min(h / obj.relax_time_s, 1.0)
            self.relax_mm = np.array([r + (f / obj.relax_stiffness_n_per_mm - r) * gain
                                      for r, f in zip(self.relax_mm.tolist(), fz)])
            limit = obj.crush_force_n(self.rice_kg)
            if total > limit:  # the wall buckles: a permanent dent that gives way until the force is down
                if not self.crushed:
                    self.crushed, self.crush_time_s = True, self.time_s
                k = np_sum([self.law.stiffness_at(t) for t in travel])
                self.dent_mm += 0.5 * (total - limit) / max(k, 1e-3)

    def _step_tangential(self, h: float) -> None:
        p = self.params
        if self.dropped:
            return
        if self.supported:
            # on the stand: the object does not move; the fingertips' contacts re-centre on it
            self.disp_mm[:] = 0.0
            self.vel_mm_s[:] = 0.0
            self.angle_rad = 0.0
            self.ang_vel = 0.0
            self.anchors_mm[:] = 0.0
            self.shear_force_n[:] = 0.0
            return
        k_t2 = p.skin.tangential_stiffness_n_per_mm
        fz = self.fz_n.tolist()
        depth = self._depths(fz)
        perp = self._perp_list
        dx, dy = self.disp_mm.tolist()
        angle = self.angle_rad
        surface = [(dx + angle * px, dy + angle * py) for px, py in perp]
        anchors = [tuple(a) for a in self.anchors_mm.tolist()]
        shear = [(sx - ax, sy - ay) for (sx, sy), (ax, ay) in zip(surface, anchors)]
        s_star = slip_distance_floats(fz, depth, self.friction, k_t2)
        s = [math.sqrt(x * x + y * y) for x, y in shear]
        if any(a > b for a, b in zip(s, s_star)):  # gross slip at those contacts: the skin holds s*,
            # the surface slides
            scale = [b / max(a, 1e-12) if a > b else 1.0 for a, b in zip(s, s_star)]
            new_shear = [(x * c, y * c) for (x, y), c in zip(shear, scale)]
            new_anchors = [(sx - nx, sy - ny) for (sx, sy), (nx, ny) in zip(surface, new_shear)]
            moved = [math.sqrt((nx - ax) * (nx - ax) + (ny - ay) * (ny - ay))
                     for (nx, ny), (ax, ay) in zip(new_anchors, anchors)]
            self.gross_slip_mm += np_sum(moved) / len(moved)
            if self.slip_onset_kg is None and self.gross_slip_mm > 0.2:
                self.slip_onset_kg = self.rice_kg
            self.anchors_mm = np.array(new_anchors)
            shear = new_shear
        forces = mindlin_floats(shear, fz, s_star, self.friction)  # on the skins
        self.shear_force_n = np.array(forces)
        lx, ly = float(self.load_n[0]), float(self.load_n[1])
        if p.obj == "cup":  # squeezing a cone pushes it towards its wide end (its rim, -y')
            ly -= np_sum(fz) * self._tan_wedge
        mass = self.mass_kg
        com_x, com_y = (float(self.com_mm[0]), float(self.com_mm[1])) if p.obj == "cup" else (0.0, 0.0)
        rice_share = self.rice_kg / mass if mass > 0 else 0.0
        torque_load = rice_share * (com_x * ly - com_y * lx)  # N mm about n'
        k_each = [k_t2 * math.sqrt(d / 2.0) if d > 0 else 0.0 for d in depth]  # N/mm, per contact
        k_total = np_sum(k_each)
        zeta = p.skin.damping_ratio
        # m [kg] * a [mm/s^2] / 1000 = F [N]
        c_lin = 2 * zeta * math.sqrt(max(k_total, 1e-9) * 1000.0 * mass)  # N s/m
        fx_sum = fy_sum = None
        for fx, fy in forces:  # in turn, as numpy sums down the rows
            fx_sum, fy_sum = (fx, fy) if fx_sum is None else (fx_sum + fx, fy_sum + fy)
        vx, vy = self.vel_mm_s.tolist()
        vx = vx + 1000.0 * (lx - fx_sum - c_lin * vx / 1000.0) / mass * h
        vy = vy + 1000.0 * (ly - fy_sum - c_lin * vy / 1000.0) / mass * h
        dx, dy = dx + vx * h, dy + vy * h
        self.vel_mm_s = np.array([vx, vy])
        self.disp_mm = np.array([dx, dy])
        inertia = mass * (35.0**2) / 2.0  # kg mm^2, a 70 mm cup
        torque = torque_load - np_sum([c * f for (px, py), (fx, fy) in zip(perp, forces)
                                       for c, f in ((px, fx), (py, fy))])  # N mm
        k_rot = np_sum([k * r2 for k, r2 in zip(k_each, self._r2_list)])
        c_rot = 2 * zeta * math.sqrt(max(k_rot, 1e-9) * 1000.0 * inertia)  # N mm s (k_rot in N mm)
        # inertia [kg mm^2] * alpha / 1000 = torque [N mm]  (1 N mm = 1 kg mm^2 / s^2 / 1000)
        ang_acc = 1000.0 * (torque - c_rot * self.ang_vel / 1000.0) / inertia
        self.ang_vel += ang_acc * h
        self.angle_rad += self.ang_vel * h
        self.slid_mm = math.sqrt(dx * dx + dy * dy)
        gone = (self.slid_mm > (p.cup.drop_slip_mm if p.obj == "cup" else 30.0)
                or (np_sum(fz) < 1e-4 and (lx != 0.0 or ly != 0.0)))
        if gone and not self.dropped:
            self.dropped, self.drop_time_s = True, self.time_s
            self.fz_n[:] = 0.0
            self.shear_force_n[:] = 0.0

    # ---- what the sensors and the experiment see --------------------------------------------
    def contact(self, finger: str) -> Contact:
        """The fingertip's contact as the twin solves it (the frame is rendered from this). Solved
        when first asked for after a step, one fingertip at a time: in real time each node asks
        for its own."""
        if self._contacts is None:  # every contact's depth and shear at once, as the step left them
            self._contacts = {}
            self._contact_state = (hertz_depth_mm(self.fz_n, self.params.skin.normal_stiffness_n_per_mm15),
                                   self._shear_mm())
        if finger not in self._contacts:
            self._contacts[finger] = self._solve_contact(finger)
        return self._contacts[finger]

    def _solve_contact(self, finger: str) -> Contact:
        p = self.params
        i = FINGERS.index(finger)
        fz = float(self.fz_n[i])
        depths, shears = self._contact_state
        depth = float(depths[i])
        if self.supported or self.dropped:
            x_mm = y_mm = 0.0
        else:
            x_mm, y_mm = (float(v) for v in shears[i])
        alpha, beta = p.surface_tilt_deg[finger]
        z = depth if fz > 0 else 0.0
        pose = ContactPose(z_mm=z, alpha_deg=float(alpha) if z > 0 else 0.0,
                           beta_deg=float(beta) if z > 0 else 0.0, x_mm=x_mm, y_mm=y_mm)
        return solve_contact(pose, self.contact_params)

    def _shear_mm(self) -> np.ndarray:
        """Each contact's elastic shear: where the object's surface is against where it stuck."""
        return (self.disp_mm[None, :] + self.angle_rad * self._perp_mm) - self.anchors_mm

    def ft_reading_n(self) -> np.ndarray:
        """The bar's FT sensor (experiment 3): the leader's force along x', y', n', with its noise."""
        noise = self.rng.normal(0.0, self.params.bar.ft_noise_n, 3)
        return self.grasp_axes() @ self.leader_force_n + noise

    def truth(self) -> dict:
        """Ground truth for logs and metrics (plain floats)."""
        c = {f: self.contact(f) for f in FINGERS}
        return {
            "time_s": self.time_s,
            "hand_command_ticks": self.hand_command_ticks,
            "hand_position_ticks": self.hand_position_ticks,
            "fx_sum_n": float(sum(x.fx_n for x in c.values())),
            "fy_sum_n": float(sum(x.fy_n for x in c.values())),
            "fz_sum_n": float(sum(x.fz_n for x in c.values())),
            **{f"{f}_fz_n": float(c[f].fz_n) for f in FINGERS},
            **{f"{f}_fy_n": float(c[f].fy_n) for f in FINGERS},
            "load_x_n": float(self.load_n[0]), "load_y_n": float(self.load_n[1]),
            "load_n_n": float(self.load_n[2]),
            "mass_kg": self.mass_kg, "rice_kg": self.rice_kg, "poured_out_kg": self.poured_out_kg,
            "crush_force_n": (self.params.cup.crush_force_n(self.rice_kg) if self.params.obj == "cup"
                              else float("inf")),
            "slid_mm": self.slid_mm, "gross_slip_mm": self.gross_slip_mm, "supported": self.supported,
            "dropped": self.dropped, "crushed": self.crushed, "tilt_deg": self.tilt_deg(),
            "arm_position_m": [float(v) for v in self.arm.position_m],
            "arm_rotvec": self.arm.rotvec(),
            "arm_velocity": [float(v) for v in self.arm.velocity],
            "leader_force_n": [float(v) for v in self.grasp_axes() @ self.leader_force_n],
            "ft_n": [float(v) for v in self.ft_reading_n()] if self.params.obj == "bar" else None,
            "leader_waypoint": self.leader_index,
            "leader_active": bool(self.leader_active),
            "leader_released_s": self.leader_released_s,
            "leader_reached": [[int(i), float(t)] for i, t in self.reached],
        }


def _limit(v: np.ndarray, max_norm: float) -> np.ndarray:
    n = math.sqrt(v.dot(v))  # np.linalg.norm's own sum for a vector, without its overhead
    return v * (max_norm / n) if n > max_norm > 0 else v
