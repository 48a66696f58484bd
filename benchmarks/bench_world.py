"""CPU cost of the simulated world: milliseconds of one core per simulated millisecond, held grasp
and pour, on one core (the real-time world service steps it at 1 kHz, so 1.0 would take a core).

It grips the empty cup, takes the stand away, pours 300 g in over 0.8 s and holds it, advancing
the world in the real-time service's 2 ms calls, and reports the cost per simulated ms of each
phase and of the contact a fingertip asks for (five a frame, 60 frames a second).

Run::

    .venv/bin/python benchmarks/bench_world.py [--seconds 2]
"""

from __future__ import annotations

import argparse
import os
import time

from microtac_farm import FINGERS
from microtac_farm.sim.world.params import WorldParams
from microtac_farm.sim.world.world import World


def _cost_ms_per_ms(world: World, seconds: float, call_s: float = 0.002) -> float:
    steps = int(round(seconds / call_s))
    t0 = time.process_time()
    for _ in range(steps):
        world.advance(call_s)
    return (time.process_time() - t0) * 1e3 / (seconds * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per phase")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    world = World(WorldParams(seed=0))
    world.command_hand(7220)  # the gentle grasp: about 0.4 N
    on_stand = _cost_ms_per_ms(world, args.seconds)
    world.remove_support()
    held = _cost_ms_per_ms(world, args.seconds)
    world.add_rice(0.3, 0.8)
    pour = 0.0
    for _ in range(10):  # the hand closes with the rice, as force feedback does (7590: 300 g held)
        world.command_hand(7220 + 370 * world.rice_kg / 0.3)
        pour += _cost_ms_per_ms(world, args.seconds / 10) / 10
    solving, n = 0.0, 300
    for _ in range(n):
        world.advance(1 / 60)
        t0 = time.process_time()
        for f in FINGERS:
            world.contact(f)
        solving += time.process_time() - t0
    contacts_ms = solving * 1e3 / (n * len(FINGERS))
    print("world, one core, ms of CPU per simulated ms (1.0 = a whole core in real time):")
    print(f"  on the stand {on_stand:.3f}, held {held:.3f}, 300 g pour and hold {pour:.3f}")
    print(f"  a fingertip's contact, solved after a step: {contacts_ms:.3f} ms")
    print(f"  (dropped {world.dropped}, crushed {world.crushed}, grasp {world.grasp_force_n():.2f} N)")


if __name__ == "__main__":
    main()
