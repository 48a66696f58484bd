"""What an experiment runs on: hand, arm, control loop, the fingertips' references and the
experimenter's hands (who adds the rice, takes the stand away, leads the bar).

- ``LockstepExperimentRig``: the world, the fingertips and the loop in one process on the simulated
  clock (tests, quick studies).
- ``LiveExperimentRig``: a running farm (the embedded default starts it: name server, world service,
  five sensor nodes on the twin) and the control loop in its thread at the camera rate; the world
  (or, on the real rig, a person prompted on the console) is the experimenter.

Both offer the same calls, so a procedure is written once.
"""

from __future__ import annotations

import logging
import time
from typing import Callable, Optional

from control_pc.control.loop import Command, ControlLoop, LoopConfig, TickInputs, TickRecord
from control_pc.hardware.base import Arm, Hand
from microtac_farm import FINGERS

log = logging.getLogger(__name__)


class Idle:
    """No commands: the hand stays where it was put (between phases)."""

    def step(self, inputs: TickInputs) -> Command:
        return Command(record={"controller": "idle"})


class ConsoleExperimenter:
    """The real rig's experimenter: a person, asked on the console. No ground truth."""

    has_truth = False

    def _ask(self, what: str) -> None:
        input(f"\n>>> {what}, then press Enter ")

    def add_rice(self, mass_kg: float, duration_s: float) -> None:
        how = "in one go" if duration_s < 1.5 else f"steadily over {duration_s:.0f} s"
        self._ask(f"pour {mass_kg * 1000:.0f} g of rice into the cup {how}")

    def remove_support(self) -> None:
        self._ask("take the cup's stand away (the hand holds it alone)")

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        self._ask("take hold of the bar and guide it origin -> x -> origin -> y -> origin -> z -> origin")

    def reset(self, seed: int, obj: str) -> None:
        self._ask(f"place a fresh {'cup' if obj == 'cup' else 'bar'} in the hand's reach")

    def truth(self) -> dict:
        return {}


class WorldExperimenter:
    """The simulated world does what the person would (through ``WorldAPI``, local or a proxy)."""

    has_truth = True

    def __init__(self, api):
        self.api = api

    def add_rice(self, mass_kg: float, duration_s: float) -> None:
        self.api.add_rice(float(mass_kg), float(duration_s))

    def remove_support(self) -> None:
        self.api.remove_support()

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        self.api.start_leader(waypoints_mm)

    def reset(self, seed: int, obj: str) -> None:
        self.api.reset_world(int(seed), obj)

    def truth(self) -> dict:
        return self.api.truth()


class ExperimentRig:
    hand: Hand
    arm: Arm
    loop: ControlLoop
    experimenter: object

    def now(self) -> float:
        raise NotImplementedError

    def wait(self, seconds: float, until: Optional[Callable[[], bool]] = None) -> bool:
        raise NotImplementedError

    def capture_references(self) -> None:
        raise NotImplementedError

    def begin_pregrasp(self) -> None:
        """The hand is about to open to the pre-grasp pose: the fingertips may take a reference."""

    def close(self) -> None:
        pass


class LockstepExperimentRig(ExperimentRig):
    def __init__(self, rig, experimenter: WorldExperimenter):
        self.rig = rig
        self.hand, self.arm, self.loop = rig.hand, rig.arm, rig.loop
        self.experimenter = experimenter

    def now(self) -> float:
        return float(self.rig.api.world.time_s)

    def wait(self, seconds: float, until: Optional[Callable[[], bool]] = None) -> bool:
        for _ in range(int(round(seconds / self.rig.dt_s))):
            self.rig.step()
            if until is not None and until():
                return True
        return until is None or until()

    def capture_references(self) -> None:
        self.rig.fingertips.capture_references()


class LiveExperimentRig(ExperimentRig):
    """The control loop runs in its own thread; procedures wait on the wall clock.

    ``time_scale`` (the embedded default on a small machine): the world, the cameras and the loop
    all run at that many simulated seconds per wall-clock second, so the procedures' times, the
    loop's clock (what the controllers see) and the waits are in simulated seconds:
    ``time_scale * time.monotonic()``. ``loop_config`` is on the wall clock (its rate and reading
    age already scaled). 1 is real time, and the real rig's only setting."""

    def __init__(self, farm, hand: Hand, arm: Arm, experimenter, loop_config: LoopConfig,
                 on_tick: Optional[Callable[[TickRecord], None]] = None,
                 node_uris: Optional[dict] = None, time_scale: float = 1.0,
                 control_token: Optional[str] = None):
        if not 0 < time_scale <= 1:
            raise ValueError(f"time_scale must be in (0, 1], got {time_scale!r}")
        self.farm = farm
        self.hand, self.arm = hand, arm
        self.experimenter = experimenter
        self.time_scale = float(time_scale)
        self.loop = ControlLoop(farm, hand, arm, Idle(), loop_config, on_tick, clock=self.now)
        self.node_uris = node_uris or {}
        self.control_token = control_token  # None: the environment's, or the controller's certificate
        # called with {finger: reference image payload} after each capture (``--record`` keeps them)
        self.on_references: Optional[Callable[[dict], None]] = None
        self.loop.start()

    def now(self) -> float:
        return self.time_scale * time.monotonic()

    def wait(self, seconds: float, until: Optional[Callable[[], bool]] = None) -> bool:
        deadline = time.monotonic() + seconds / self.time_scale
        while time.monotonic() < deadline:
            if self.loop.error is not None:
                raise self.loop.error
            if until is not None and until():
                return True
            time.sleep(0.005)
        return until is None or until()

    def _node_uris(self) -> dict:
        uris = dict(self.node_uris) or dict(getattr(self.farm, "pinned_uris", {}))
        if not all(f in uris for f in FINGERS):
            from microtac_farm.node.daemon import name_server_proxy

            with name_server_proxy(self.farm.ns_host, self.farm.ns_port) as ns:
                for f in FINGERS:
                    uris.setdefault(f, str(ns.lookup(f"microtac.sensor.{f}")))
        return uris

    def _each_node(self, call) -> dict:
        """``{finger: call(node)}`` for every node, each through a controller's proxy."""
        from microtac_farm.node.security import controller_proxy

        out = {}
        for finger, uri in self._node_uris().items():
            with controller_proxy(uri, self.control_token, timeout_s=2.0) as node:
                out[finger] = call(node)
        return out

    def begin_pregrasp(self) -> None:
        self._each_node(lambda node: node.set_phase("pregrasp"))

    def capture_references(self) -> None:
        """Every node takes its next frame as the no-contact reference (the hand is open); that
        ends each node's pregrasp phase."""
        references = self._each_node(lambda node: node.capture_reference())
        if self.on_references is not None:
            self.on_references(references)

    def sensor_uris(self) -> dict:
        """Each finger's node URI: as given, as pinned, or as the name server has it."""
        return self._node_uris()

    def close(self) -> None:
        self.loop.stop()
