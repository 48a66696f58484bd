"""What an experiment runs on: hand, arm, control loop, the fingertips' references and the
experimenter's hands (who adds the rice, takes the stand away, leads the bar).

- ``LockstepExperimentRig``: the world, the fingertips and the loop in one process on the simulated
  clock (tests, quick studies).
- ``LiveExperimentRig``: a running farm (the embedded default starts it: name server, world service,
  five sensor nodes on the twin) and the control loop in its thread at the camera rate; the world
  (``microtac_farm.sim.world.experimenter``, or on the real rig a person prompted on the console)
  is the experimenter.

Both offer the same calls, so a procedure is written once.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from typing import TYPE_CHECKING, Callable, Optional, TextIO

import Pyro5.errors

from control_pc.control.loop import Command, ControlLoop, LoopConfig, TickInputs, TickRecord
from control_pc.hardware.base import Arm, Hand
from microtac_farm import FINGERS
from microtac_farm.common.errors import NodeUnreachableError

if TYPE_CHECKING:
    from microtac_farm.sim.world.experimenter import WorldExperimenter

log = logging.getLogger(__name__)


class Idle:
    """No commands: the hand stays where it was put (between phases)."""

    def step(self, inputs: TickInputs) -> Command:
        return Command(record={"controller": "idle"})


class ConsoleExperimenter:
    """The real rig's experimenter: a person, asked on the console. No ground truth: after each
    trial the person says what became of the object (``judge``), one key each answer.

    On a terminal one keypress answers; from a pipe or a file (a script, the tests) one line does.
    At the end of the input (no one at the console, or ``</dev/null``) nothing blocks: every later
    prompt is skipped and every trial is not judged (``judge`` answers None).

    Example (scripted)::

        ConsoleExperimenter(io.StringIO("n\\n")).judge("step-100g-1", "cup")
    """

    has_truth = False

    #: the keys that answer "what became of the cup?" -> (dropped, crushed)
    CUP_KEYS = {"d": (True, False), "c": (False, True), "b": (True, True), "n": (False, False)}

    def __init__(self, stdin: Optional[TextIO] = None, stdout: Optional[TextIO] = None, max_tries: int = 5):
        self.stdin = stdin if stdin is not None else sys.stdin
        self.stdout = stdout if stdout is not None else sys.stdout
        self.max_tries = int(max_tries)
        self.at_end = False  # the input has ended: no one answers

    # -- the console -----------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        self.stdout.write(text)
        self.stdout.flush()

    def _is_terminal(self) -> bool:
        try:
            return self.stdin.isatty()
        except (AttributeError, ValueError):
            return False

    def _read(self) -> Optional[str]:
        """One answer: a key on a terminal, else a line; None at the end of the input."""
        if self.at_end:
            return None
        if self._is_terminal():
            text = _read_key(self.stdin)
        else:
            try:
                text = self.stdin.readline()
            except (OSError, ValueError):  # closed or unreadable: no one is there
                text = ""
        if text == "" or text == "\x04":  # end of the input (Ctrl-D on a terminal)
            self.at_end = True
            log.warning("console experimenter: the input ended; the remaining prompts are skipped"
                        " and the trials are not judged")
            return None
        return text.strip().lower()

    def _ask(self, what: str) -> None:
        if self.at_end:
            return
        self._say(f"\n>>> {what}, then press Enter ")
        if self._is_terminal():
            try:
                self.stdin.readline()
                return
            except (OSError, ValueError):
                self.at_end = True
                return
        self._read()

    def _choose(self, question: str, keys: dict) -> Optional[object]:
        """``keys[answer]``, asked until one of ``keys`` is pressed (``max_tries`` times); None when
        there is no answer."""
        if self.at_end:
            return None
        choices = "/".join(keys)
        with self._keypress_mode():
            for _ in range(self.max_tries):
                self._say(f"\n??? {question} [{choices}] ")
                answer = self._read()
                if answer is None:
                    return None
                if answer in keys:
                    self._say(f"{answer}\n" if self._is_terminal() else "")
                    return keys[answer]
                self._say(f"\n    {answer!r} is not one of {choices}")
        log.warning("console experimenter: no valid answer to %r in %d tries: not judged", question,
                    self.max_tries)
        return None

    @contextlib.contextmanager
    def _keypress_mode(self):
        """On a terminal, each key reaches ``_read`` as it is pressed (cbreak mode, set before the
        question is shown, so no key typed after it waits in a line buffer), restored after."""
        if not self._is_terminal():
            yield
            return
        import termios
        import tty

        fd = self.stdin.fileno()
        saved = termios.tcgetattr(fd)
        try:
            tty.setcbreak(fd)
            yield
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    # -- the experimenter's calls -----------------------------------------------------------------
    def add_rice(self, mass_kg: float, duration_s: float) -> None:
        how = "in one go" if duration_s < 1.5 else f"steadily over {duration_s:.0f} s"
        self._ask(f"pour {mass_kg * 1000:.0f} g of rice into the cup {how}")

    def remove_support(self) -> None:
        self._ask("take the cup's stand away (the hand holds it alone)")

    def start_leader(self, waypoints_mm: Optional[list] = None) -> None:
        self._ask("take hold of the bar and guide it origin -> x -> origin -> y -> origin -> z -> origin"
                  " (rest under 3 s at each point), then let go")

    def reset(self, seed: int, obj: str) -> None:
        self._ask(f"place a fresh {'cup' if obj == 'cup' else 'bar'} in the hand's reach")

    def judge(self, trial: str, obj: str) -> dict:
        """What became of the object, as the person saw it; None for what was not answered.

        cup: ``{"dropped", "crushed"}`` (d dropped, c crushed, b both, n neither);
        bar: ``{"dropped", "followed_path"}`` (d dropped, n held; y / n the arm followed to every
        waypoint)."""
        if obj == "cup":
            got = self._choose(f"{trial}: the cup - d dropped, c crushed, b both, n neither?", self.CUP_KEYS)
            dropped, crushed = got if got is not None else (None, None)
            return {"dropped": dropped, "crushed": crushed}
        dropped = self._choose(f"{trial}: the bar - d dropped, n held?", {"d": True, "n": False})
        followed = self._choose(f"{trial}: did the arm follow the bar to every waypoint - y yes, n no?",
                                {"y": True, "n": False})
        return {"dropped": dropped, "followed_path": followed}

    def truth(self) -> dict:
        return {}


def _read_key(stream: TextIO) -> str:
    """One keypress from a terminal in cbreak mode (``_keypress_mode``): no Enter needed."""
    try:
        return os.read(stream.fileno(), 1).decode(errors="replace")
    except OSError:
        return ""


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

    def resume(self) -> None:
        """Go on after a service the rig depends on died and came back (the live rig)."""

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
        """Wait ``seconds`` of the experiment's time, or until ``until()`` is true: it is asked once
        each control tick, after the tick is logged (asked more often it would find nothing new,
        and take the loop's CPU for it)."""
        deadline = time.monotonic() + seconds / self.time_scale
        seen = self.loop.wait_tick(-1, 0.0)
        while True:
            if self.loop.error is not None:
                raise self.loop.error
            if until is not None and until():
                return True
            left = deadline - time.monotonic()
            if left <= 0:
                return until is None
            seen = self.loop.wait_tick(seen, min(left, 0.05))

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
            try:
                with controller_proxy(uri, self.control_token, timeout_s=2.0) as node:
                    out[finger] = call(node)
            except Pyro5.errors.CommunicationError as exc:  # dead, or restarting: a typed error
                raise NodeUnreachableError(f"sensor '{finger}' at {uri} did not answer:"
                                           f" {type(exc).__name__}: {exc}") from exc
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

    def resume(self) -> None:
        """After a service the loop commands died and came back: the loop runs again (on Idle)."""
        self.loop.set_controller(Idle())
        self.loop.resume()

    def close(self) -> None:
        self.loop.stop()
