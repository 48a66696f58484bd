"""``farm replay RUN_FOLDER``: the open-loop regression a lab runs before a changed controller
touches the real hand.

For each recorded trial, five real sensor nodes (processes, with a name server) serve the trial's
recorded frames at their recorded times from a replay source, with the run's models and the
trial's no-contact references. The same controllers the run used step through the recorded ticks
in order, each tick given the readings of the frames the run's tick used, the hand position and
arm pose it measured, and its time; the mock hand and arm take the commands. Each command is
compared with the recorded one.

A frame that a node's pipeline skipped (a loaded machine takes the newest frame) is sent to that
node's ``predict`` instead: the same node, model and reference, so every tick is stepped and no
controller state is lost; the report counts how many readings came each way.

Ticks the run held on stale readings are held here too. Controllers whose commands depend on the
procedure's own state (a constant hold, the leader-follower's baseline) are not compared; the
report says how many ticks that leaves out.

Example::

    farm replay outputs/exp1/20261217-120000 --tolerance-ticks 1
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import Pyro5.api
import Pyro5.errors
import yaml

from control_pc.control.adapters import ForceFeedbackStep, GentleGraspStep, GravityScaledStep
from control_pc.control.loop import ControlLoop, LoopConfig
from control_pc.controllers import ControlGains, ForceFeedback, GentleGrasp, GravityScaledPair
from control_pc.controllers.config import gains_from_run
from control_pc.experiments.recording import read_ticks
from control_pc.farm.reading import Reading
from control_pc.hardware.base import Arm, Hand
from microtac_farm import FINGERS, resources
from microtac_farm.common.errors import FarmError, StaleReadingError
from microtac_farm.common.recordings import load_frame, read_recording
from microtac_farm.node import wire  # noqa: F401  (our errors cross the wire typed)
from microtac_farm.node.sensor import image_payload

log = logging.getLogger(__name__)

#: the default tolerance: the same frames through the same models and controllers give the same
#: commands; a hand tick is the SoftHand's resolution
TOLERANCE_TICKS = 1.0
TOLERANCE_M_S = 1e-4


class ReplayError(FarmError):
    """A recorded run cannot be replayed: a file is missing or does not fit the run."""


def _controllers(gains: ControlGains, limits: tuple, trial: str) -> dict:
    """What the procedures build, by the name each writes in the tick log."""
    scaling = not trial.startswith("pour-unscaled")
    pair = dataclasses.replace(gains.gravity_scaled, gravity_scaling=scaling)
    return {
        "gentle": lambda: GentleGraspStep(GentleGrasp(gains.gentle, limits)),
        "force_feedback": lambda: ForceFeedbackStep(ForceFeedback(gains.force_feedback, limits)),
        "gravity_scaled": lambda: GravityScaledStep(GravityScaledPair(pair, limits)),
    }


class ReplayHand(Hand):
    """Reports the hand position the run measured at the tick being replayed; keeps what it is sent."""

    def __init__(self, limits_ticks: tuple[int, int]):
        self._limits = (int(limits_ticks[0]), int(limits_ticks[1]))
        self.measured_ticks = 0
        self.sent: Optional[int] = None

    @property
    def limits_ticks(self) -> tuple[int, int]:
        return self._limits

    def activate(self) -> None:
        pass

    def deactivate(self) -> None:
        pass

    def set_position(self, position_ticks: float) -> int:
        self.sent = self.clamp(position_ticks)
        return self.sent

    def position_ticks(self) -> int:
        return self.measured_ticks

    def current_ma(self) -> int:
        return 0


class ReplayArm(Arm):
    """Reports the arm pose the run measured at the tick being replayed; keeps what it is sent."""

    def __init__(self):
        self.pose = np.zeros(6)
        self.velocity: Optional[np.ndarray] = None

    def tcp_pose(self) -> np.ndarray:
        return self.pose

    def speed_l(self, velocity, acceleration: float = 0.5, time_s: float = 0.0) -> None:
        self.velocity = np.asarray(velocity, dtype=float)

    def move_l(self, pose, speed: float = 0.1, acceleration: float = 0.5, asynchronous: bool = False) -> None:
        self.pose = np.asarray(pose, dtype=float)

    def stop(self) -> None:
        pass

    def fault(self) -> str:
        return ""

    def moving(self) -> bool:
        return False


class _Collector(threading.Thread):
    """Every reading one replay node's pipeline produced, by the node's frame index."""

    def __init__(self, finger: str, uri: str):
        super().__init__(name=f"replay-{finger}", daemon=True)
        self.finger, self.uri = finger, uri
        self.readings: dict[int, dict] = {}
        self.last = -1
        self.halt = threading.Event()
        self._lock = threading.Lock()

    def run(self) -> None:
        with Pyro5.api.Proxy(self.uri) as node:
            node._pyroTimeout = 5.0
            while not self.halt.is_set():
                got = node.readings(self.last, 120)
                with self._lock:
                    for r in got:
                        self.readings[int(r["frame_index"])] = r
                        self.last = max(self.last, int(r["frame_index"]))
                self.halt.wait(0.05)

    def get(self, index: int) -> Optional[dict]:
        with self._lock:
            return self.readings.get(index)

    def passed(self, index: int) -> bool:
        with self._lock:
            return self.last > index + 120  # the node's buffer no longer holds it


class _TickReadings:
    """The loop's reading source: the readings of the frames the recorded tick used."""

    def __init__(self):
        self.current: dict[str, Reading] = {}

    def latest(self, finger: str, max_age_s: Optional[float] = None) -> Reading:
        if finger not in self.current:
            raise StaleReadingError(f"replay: no reading for '{finger}' at this tick")
        return self.current[finger]


@dataclass
class TrialReplay:
    trial: str
    ticks: int = 0
    compared: int = 0
    held: int = 0
    not_compared: dict = field(default_factory=dict)  # controller -> ticks
    max_hand_diff_ticks: float = 0.0
    max_arm_diff_m_s: float = 0.0
    from_pipeline: int = 0
    from_predict: int = 0
    worst_tick_s: Optional[float] = None

    def passed(self, tol_ticks: float, tol_m_s: float) -> bool:
        return (self.compared > 0 and self.max_hand_diff_ticks <= tol_ticks
                and self.max_arm_diff_m_s <= tol_m_s)


def _weights_path(path: str, where: str) -> Path:
    """A recorded model path as it is, or, relative, inside the data root (``weights/<finger>/...``)."""
    p = Path(path)
    if not p.is_absolute():
        p = resources.data_path(*p.parts)
    if not p.is_file():
        raise ReplayError(f"{where}: model weights {path} not found (looked at {p})")
    return p


def _float(row: dict, key: str) -> Optional[float]:
    v = row.get(key)
    return None if v in (None, "") else float(v)


class RunReplay:
    """One recorded run's folder, checked; ``replay(trial)`` replays one trial on real nodes."""

    def __init__(self, run_folder: Path):
        self.run = Path(run_folder)
        self.record = self.run / "record"
        for need in (self.run / "config.json", self.run / "ticks.csv", self.record / "nodes.json",
                     self.record / "hand.json"):
            if not need.is_file():
                raise ReplayError(f"{self.run} is not a recorded run: {need.name} is missing"
                                  " (record with `farm run ... --record`)")
        config = json.loads((self.run / "config.json").read_text())
        self.gains = gains_from_run(config["gains"], f"{self.run / 'config.json'}: gains")
        self.nodes = json.loads((self.record / "nodes.json").read_text())
        self.limits = tuple(json.loads((self.record / "hand.json").read_text())["limits_ticks"])
        self.ticks = read_ticks(self.run / "ticks.csv")
        self.frames = {f: read_recording(self.record / "frames" / f) for f in FINGERS}
        self._frame_rows = {f: {int(i): n for n, i in enumerate(rec.column("frame_index"))}
                            for f, rec in self.frames.items()}

    def trials(self) -> list[str]:
        return self.ticks.trials()

    def _node_config(self, finger: str, trial: str, start: int, port: int, ns_port: int,
                     folder: Path) -> Path:
        node = self.nodes[finger]
        size = node["processing"]["size"]
        reference = self.record / "references" / finger / f"{trial}.png"
        if not reference.is_file():
            raise ReplayError(f"{self.run}: trial {trial} has no recorded reference for '{finger}'"
                              f" ({reference})")
        model = dict(node.get("model") or {})
        if not model:
            raise ReplayError(f"{self.run}: node '{finger}' ran no model; there is nothing to replay")
        model["weights"] = str(_weights_path(model["weights"], f"{self.record / 'nodes.json'}: '{finger}'"))
        raw = {
            "finger": finger,
            "source": {"type": "replay", "path": str(self.record / "frames" / finger), "rate_hz": None,
                       "loop": False, "start": int(start), "preload": True},
            # the recorded frames are already processed: gray, cropped and resized, so this is the
            # identity (the model's size and interpolation, nothing else)
            "processing": {"gray": True, "bbox": None, "size": list(size),
                           "interpolation": node["processing"]["interpolation"], "threshold": None,
                           "circle_mask_radius": None},
            "reference": str(reference),
            "model": model,
            "node": {"host": "127.0.0.1", "port": port, "object_id": f"microtac.sensor.{finger}",
                     "name_server": {"host": "127.0.0.1", "port": ns_port}},
        }
        path = folder / f"{finger}.yaml"
        path.write_text(yaml.safe_dump(raw))
        return path

    def replay(self, trial: str, work: Path, progress=None) -> TrialReplay:
        from control_pc.launcher import LocalFarm, free_port, wait_port

        rows = self.ticks.where(trial=trial).rows
        if not rows:
            raise ReplayError(f"{self.run}: no ticks of trial {trial!r}; it has {self.trials()}")
        used = {f: [int(r[f"{f}_frame"]) for r in rows if r.get(f"{f}_frame") not in (None, "")]
                for f in FINGERS}
        starts = {}
        for f in FINGERS:
            if not used[f]:
                raise ReplayError(f"{self.run}: trial {trial} has no frame indices for '{f}'")
            first = min(used[f])
            if first not in self._frame_rows[f]:
                raise ReplayError(f"{self.run}: frame #{first} of '{f}' (trial {trial}) was not recorded")
            starts[f] = self._frame_rows[f][first]
        work.mkdir(parents=True, exist_ok=True)
        local = LocalFarm(ns_port=free_port(), log_dir=work / "processes")
        collectors: dict[str, _Collector] = {}
        try:
            local.start_name_server()
            ports = {f: free_port() for f in FINGERS}
            for f, port in ports.items():
                cfg = self._node_config(f, trial, starts[f], port, local.ns_port, work)
                local.start_node(str(cfg), port=port, finger=f, wait=False)
                collectors[f] = _Collector(f, f"PYRO:microtac.sensor.{f}@127.0.0.1:{port}")
            for f, port in ports.items():
                if not wait_port("127.0.0.1", port, timeout_s=60, proc=local.nodes[f]):
                    raise ReplayError(f"replay node '{f}' did not start (its log: {work / 'processes'})")
                collectors[f].start()
            return self._step(trial, rows, starts, collectors, progress)
        finally:
            for c in collectors.values():
                c.halt.set()
            local.close()

    def _reading(self, finger: str, recorded_index: int, start: int, collector: _Collector,
                 node, result: TrialReplay) -> Reading:
        """The replay node's reading of the frame the run's tick used."""
        replay_index = self._frame_rows[finger][recorded_index] - start
        deadline = time.monotonic() + 10.0
        while True:
            data = collector.get(replay_index)
            if data is not None:
                result.from_pipeline += 1
                break
            if collector.passed(replay_index) or time.monotonic() > deadline:
                # the pipeline took a newer frame: the same node predicts this one on request
                image = load_frame(self.frames[finger].images[replay_index + start])
                if image.ndim == 3:  # a grey PNG written by another tool as three equal channels
                    image = image[..., 0]
                out = node.predict(image_payload(np.ascontiguousarray(image)))
                data = {"finger": finger, "frame_index": replay_index, "capture_time_s": 0.0,
                        "node_time_s": 0.0, "ssim": out["ssim"], "predictions": out["predictions"]}
                result.from_predict += 1
                break
            time.sleep(0.002)
        return Reading.from_wire(data)

    def _step(self, trial: str, rows: list, starts: dict, collectors: dict, progress) -> TrialReplay:
        result = TrialReplay(trial)
        hand, arm, readings = ReplayHand(self.limits), ReplayArm(), _TickReadings()
        factories = _controllers(self.gains, self.limits, trial)
        loop = ControlLoop(readings, hand, arm, controller=None, config=LoopConfig(max_reading_age_s=1e9))
        proxies = {f: Pyro5.api.Proxy(c.uri) for f, c in collectors.items()}
        for p in proxies.values():
            p._pyroTimeout = 10.0
        current = None
        try:
            for row in rows:
                result.ticks += 1
                if progress is not None:
                    progress.update(1)
                name = row.get("controller") or ""
                if row.get("stale"):
                    result.held += 1
                    continue
                if name != current:
                    current = name
                    loop.set_controller(factories[name]() if name in factories else None)
                if loop.controller is None:
                    if name:
                        result.not_compared[name] = result.not_compared.get(name, 0) + 1
                    continue
                readings.current = {
                    f: self._reading(f, int(row[f"{f}_frame"]), starts[f], collectors[f], proxies[f], result)
                    for f in FINGERS}
                hand.measured_ticks = int(float(row["hand_position_ticks"]))
                pose = [_float(row, f"arm_{k}") for k in ("x_m", "y_m", "z_m", "rx", "ry", "rz")]
                arm.pose = np.array([0.0 if v is None else v for v in pose])
                hand.sent, arm.velocity = None, None
                record = loop.tick(float(row["time_s"]))
                self._compare(row, record.command, result)
        finally:
            for p in proxies.values():
                p._pyroRelease()
        return result

    @staticmethod
    def _compare(row: dict, command, result: TrialReplay) -> None:
        result.compared += 1
        recorded = _float(row, "hand_command_ticks")
        replayed = command.hand_position_ticks
        if (recorded is None) != (replayed is None):
            diff = float("inf")
        else:
            diff = 0.0 if recorded is None else abs(float(replayed) - recorded)
        if diff > result.max_hand_diff_ticks:
            result.max_hand_diff_ticks, result.worst_tick_s = diff, float(row["time_s"])
        v_rec = [_float(row, f"v_cmd_{k}") for k in "xyz"]
        v_new = command.record.get("v_base_m_s")
        if v_new is not None or any(v is not None for v in v_rec):
            if v_new is None or any(v is None for v in v_rec):
                dv = float("inf")
            else:
                dv = float(np.max(np.abs(np.asarray(v_new, float) - np.asarray(v_rec, float))))
            result.max_arm_diff_m_s = max(result.max_arm_diff_m_s, dv)


def replay_run(run_folder: str, trials: Optional[list] = None, tolerance_ticks: float = TOLERANCE_TICKS,
               tolerance_m_s: float = TOLERANCE_M_S, out: Optional[str] = None) -> tuple[bool, list]:
    """Replay ``trials`` (default: every trial) of a recorded run; print and return the verdict."""
    from tqdm import tqdm

    run = RunReplay(Path(run_folder))
    names = trials or run.trials()
    unknown = [t for t in names if t not in run.trials()]
    if unknown:
        raise ReplayError(f"{run_folder}: no trial {unknown}; it has {run.trials()}")
    work = Path(out) if out else run.run / "replay"
    results = []
    for name in names:
        n = len(run.ticks.where(trial=name))
        with tqdm(total=n, desc=f"replay {name}", unit="tick") as bar:
            results.append(run.replay(name, work / name, progress=bar))
    ok = True
    for r in results:
        passed = r.passed(tolerance_ticks, tolerance_m_s)
        ok &= passed
        left = ", ".join(f"{k} {v}" for k, v in r.not_compared.items()) or "none"
        print(f"{r.trial}: {r.compared} of {r.ticks} ticks compared ({r.held} held on stale readings as"
              f" recorded; not compared: {left}); readings {r.from_pipeline} from the nodes' pipelines,"
              f" {r.from_predict} by predict")
        print(f"  largest difference: hand {r.max_hand_diff_ticks:.3g} ticks (tolerance {tolerance_ticks:g})"
              f"{'' if r.worst_tick_s is None else f' at t={r.worst_tick_s:.3f} s'},"
              f" arm {r.max_arm_diff_m_s:.3g} m/s (tolerance {tolerance_m_s:g}):"
              f" {'pass' if passed else 'FAIL'}")
    work.mkdir(parents=True, exist_ok=True)
    (work / "replay.json").write_text(json.dumps(
        {"run": str(run.run), "tolerance_ticks": tolerance_ticks, "tolerance_m_s": tolerance_m_s,
         "passed": ok, "trials": [dataclasses.asdict(r) for r in results]}, indent=2, default=float))
    print(f"replay {'passed' if ok else 'FAILED'}: {len(results)} trial(s); wrote {work / 'replay.json'}")
    return ok, results


def register(subparsers) -> None:
    r = subparsers.add_parser(
        "replay", help="replay a recorded run through real sensor nodes and compare the commands",
        description="Serve a run's recorded frames from five real sensor nodes at their recorded"
                    " times, run the same controllers on mock hardware, and compare every command"
                    " with the recorded one.",
        epilog="example: farm replay outputs/exp1/20261217-120000 --trial step-100g-1")
    r.add_argument("run_folder", help="a run folder written by `farm run ... --record`")
    r.add_argument("--trial", nargs="+", default=None, help="trials to replay (default: all)")
    r.add_argument("--tolerance-ticks", type=float, default=TOLERANCE_TICKS,
                   help="largest hand command difference that passes (default: %(default)s)")
    r.add_argument("--tolerance-m-s", type=float, default=TOLERANCE_M_S,
                   help="largest arm velocity difference that passes (default: %(default)s)")
    r.add_argument("--out", default=None, help="where the replay writes (default: RUN_FOLDER/replay)")
    r.set_defaults(func=lambda a: 0 if replay_run(a.run_folder, a.trial, a.tolerance_ticks,
                                                  a.tolerance_m_s, a.out)[0] else 1)
