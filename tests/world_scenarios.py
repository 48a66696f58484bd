"""Fixed scenarios of the simulated world, for comparing one way of stepping it against another.

Each scenario drives a ``World`` with scripted commands every 1/60 s (as the control loop does),
through the phases the experiments reach: a gentle grasp lifted off its stand, rice poured as a
ramp under a proportional hand law, a crushing grasp, a slip and drop, a pour by rotating the arm,
and the bar pulled about by the leader. ``trajectory(name)`` returns every recorded quantity at
every tick as one float array per key.

``tests/data/world_reference.npz`` holds these trajectories as the world's step computed them before
it was written with plain floats (commit dbe75f5); ``python tests/world_scenarios.py`` writes them
again from the code checked out.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from microtac_farm import FINGERS
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.world import World

TICK_S = 1.0 / 60.0
RECORD_EVERY = 3  # ticks (a difference anywhere carries on into the recorded ticks)
REFERENCE = Path(__file__).parent / "data" / "world_reference.npz"


def _record(w: World, out: dict) -> None:
    c = {f: w.contact(f) for f in FINGERS}
    row = {
        "time_s": w.time_s, "hand_position_ticks": w.hand_position_ticks, "rice_kg": w.rice_kg,
        "poured_out_kg": w.poured_out_kg, "dent_mm": w.dent_mm, "shift_mm": w.shift_mm,
        "slid_mm": w.slid_mm, "gross_slip_mm": w.gross_slip_mm, "angle_rad": w.angle_rad,
        "dropped": float(w.dropped), "crushed": float(w.crushed), "max_grasp_force_n": w.max_grasp_force_n,
        "servo_integral_ticks": w.servo_integral_ticks,
    }
    vectors = {"fz_n": w.fz_n, "shear_force_n": w.shear_force_n, "relax_mm": w.relax_mm,
               "disp_mm": w.disp_mm, "vel_mm_s": w.vel_mm_s, "anchors_mm": w.anchors_mm, "com_mm": w.com_mm,
               "load_n": w.load_n, "arm_position_m": w.arm.position_m, "arm_velocity": w.arm.velocity,
               "arm_rotvec": np.array(w.arm.rotvec()), "leader_force_n": w.leader_force_n,
               "contact_forces_n": np.array([[c[f].fx_n, c[f].fy_n, c[f].fz_n] for f in FINGERS]),
               "contact_depth_mm": np.array([c[f].depth_mm for f in FINGERS]),
               "contact_shear_mm": np.array([c[f].elastic_shear_mm for f in FINGERS])}
    for k, v in row.items():
        out.setdefault(k, []).append(float(v))
    for k, v in vectors.items():
        out.setdefault(k, []).append(np.array(v, dtype=float).ravel())


def _run(w: World, seconds: float, command, out: dict) -> None:
    for i in range(int(round(seconds / TICK_S))):
        command(w)
        w.advance(TICK_S)
        if i % RECORD_EVERY == 0:
            _record(w, out)


def _hold(ticks: float):
    return lambda w: w.command_hand(ticks)


def _p_law(base_ticks: float, gain_ticks_per_n: float):
    """A proportional hand law on the summed y-shear, as force feedback closes on the rice."""
    def command(w: World) -> None:
        fy = sum(w.contact(f).fy_n for f in FINGERS)
        w.command_hand(base_ticks + gain_ticks_per_n * fy)
    return command


def scenario_ramp(out: dict) -> None:
    w = World(WorldParams(seed=3))
    _run(w, 1.0, _hold(7220), out)
    w.remove_support()
    _run(w, 0.5, _hold(7220), out)
    w.add_rice(0.3, 8.0)
    _run(w, 9.5, _p_law(7220, 110.0), out)


def scenario_step(out: dict) -> None:
    w = World(WorldParams(seed=1))
    _run(w, 1.0, _hold(7220), out)
    w.remove_support()
    w.add_rice(0.2, 0.8)
    _run(w, 3.0, _p_law(7220, 140.0), out)


def scenario_crush(out: dict) -> None:
    w = World(WorldParams(seed=2))
    _run(w, 1.0, _hold(7700), out)
    w.remove_support()
    _run(w, 1.5, _hold(7900), out)


def scenario_drop(out: dict) -> None:
    w = World(WorldParams(seed=4))
    _run(w, 1.0, _hold(7220), out)
    w.remove_support()
    w.add_rice(0.3, 0.8)
    _run(w, 2.5, _hold(7220), out)


def scenario_pour(out: dict) -> None:
    w = World(WorldParams(seed=5))
    _run(w, 1.0, _hold(7500), out)
    w.remove_support()
    w.add_rice(0.2, 0.8)
    _run(w, 1.5, _p_law(7500, 110.0), out)

    def turn(rate: float):
        def command(w: World) -> None:
            _p_law(7500, 110.0)(w)
            w.command_arm_velocity([0.0, 0.0, 0.0, rate, 0.0, 0.0], 2.0, 0.1)
        return command

    _run(w, 2.5, turn(0.85), out)
    _run(w, 1.0, _p_law(7500, 110.0), out)
    _run(w, 2.5, turn(-0.85), out)


def scenario_leader(out: dict) -> None:
    w = World(WorldParams(seed=6, obj="bar"))
    _run(w, 1.0, _hold(7700), out)
    w.start_leader([[0.0, 0.0, 0.0], [60.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 40.0]])

    def follow(w: World) -> None:  # an admittance law on the fingertips' summed shear
        w.command_hand(7700)
        f = np.array([sum(w.contact(g).forces_n[i] for g in FINGERS) for i in range(2)] + [0.0])
        w.command_arm_velocity(list(0.01 * (w.grasp_axes().T @ f)) + [0.0, 0.0, 0.0], 1.0, 0.1)

    _run(w, 6.0, follow, out)


SCENARIOS = {"ramp": scenario_ramp, "step": scenario_step, "crush": scenario_crush, "drop": scenario_drop,
             "pour": scenario_pour, "leader": scenario_leader}


def trajectory(name: str) -> dict:
    out: dict = {}
    SCENARIOS[name](out)
    return {k: np.array(v, dtype=float) for k, v in out.items()}


def write_reference(path: Path = REFERENCE) -> None:
    arrays = {f"{name}/{k}": v for name in SCENARIOS for k, v in trajectory(name).items()}
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    write_reference(Path(sys.argv[1]) if len(sys.argv) > 1 else REFERENCE)
