"""``farm run ... --record``: every frame each node processed, and every hand and arm command.

The frames are fetched from each node's buffer of its newest processed frames (``frames()``, about
4 s deep) by one thread per node in a process of its own (``python -m control_pc.replay.record``),
so that none of that work shares the control loop's interpreter, and written as lossless PNGs in
the lab layout that the replay source reads. The commands are logged by thin wrappers around the
real hand and arm adapters, as they are sent.

Example::

    hand, arm = RecordingHand(hand, log), RecordingArm(arm, log)
    with FrameRecorder(folder / "record", node_uris):
        ...  # the run
"""

from __future__ import annotations

import csv
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np
import Pyro5.api
import Pyro5.errors

from control_pc.hardware.base import Arm, Hand
from microtac_farm.node import wire  # noqa: F401  (our errors cross the wire typed)
from microtac_farm.node.sensor import image_from_payload

log = logging.getLogger(__name__)

# OpenCV's default PNG settings: for these frames both the fastest (0.17 ms a 160x90 frame) and the
# smallest (5.3 kB); compression 9 with the filtered strategy took 4.9 ms for 5.4 kB
PNG: list = []
# which trial a frame belongs to is in ticks.csv (``<finger>_frame``), where the trial is known
TARGETS_COLUMNS = ("sensor_image", "time_s", "frame_index")


class CommandLog:
    """``commands.jsonl``: one line per command, flushed as written (a killed run keeps them)."""

    def __init__(self, path: Path, clock: Callable[[], float] = time.monotonic):
        self.path = Path(path)
        self.clock = clock
        self._fh = open(self.path, "a", buffering=1)  # noqa: SIM115 - closed in close()
        self._lock = threading.Lock()
        self.n = 0

    def write(self, device: str, call: str, args: dict, sent=None) -> None:
        line = json.dumps({"time_s": self.clock(), "device": device, "call": call, "args": args,
                           "sent": sent}, default=float)
        with self._lock:
            if not self._fh.closed:
                self._fh.write(line + "\n")
                self.n += 1

    def close(self) -> None:
        with self._lock:
            self._fh.close()


class RecordingHand(Hand):
    """The hand, with every command it is sent logged."""

    def __init__(self, hand: Hand, commands: CommandLog):
        self.inner, self.commands = hand, commands
        self.name = hand.name

    @property
    def limits_ticks(self) -> tuple[int, int]:
        return self.inner.limits_ticks

    def activate(self) -> None:
        self.inner.activate()
        self.commands.write("hand", "activate", {})

    def deactivate(self) -> None:
        self.inner.deactivate()
        self.commands.write("hand", "deactivate", {})

    def set_position(self, position_ticks: float) -> int:
        sent = self.inner.set_position(position_ticks)
        self.commands.write("hand", "set_position", {"position_ticks": float(position_ticks)}, sent)
        return sent

    def position_ticks(self) -> int:
        return self.inner.position_ticks()

    def current_ma(self) -> int:
        return self.inner.current_ma()

    def describe(self) -> dict:
        return self.inner.describe()

    def close(self) -> None:
        self.inner.close()


class RecordingArm(Arm):
    """The arm, with every command it is sent logged."""

    def __init__(self, arm: Arm, commands: CommandLog):
        self.inner, self.commands = arm, commands
        self.name = arm.name

    def tcp_pose(self) -> np.ndarray:
        return self.inner.tcp_pose()

    def speed_l(self, velocity, acceleration: float = 0.5, time_s: float = 0.0) -> None:
        self.inner.speed_l(velocity, acceleration, time_s)
        self.commands.write("arm", "speed_l", {"velocity": [float(v) for v in velocity],
                                                "acceleration": float(acceleration), "time_s": float(time_s)})

    def move_l(self, pose, speed: float = 0.1, acceleration: float = 0.5, asynchronous: bool = False) -> None:
        self.inner.move_l(pose, speed, acceleration, asynchronous)
        self.commands.write("arm", "move_l", {"pose": [float(v) for v in pose], "speed": float(speed),
                                               "acceleration": float(acceleration),
                                               "asynchronous": bool(asynchronous)})

    def stop(self) -> None:
        self.inner.stop()
        self.commands.write("arm", "stop", {})

    def fault(self) -> str:
        return self.inner.fault()

    def moving(self) -> bool:
        return self.inner.moving()

    def describe(self) -> dict:
        return self.inner.describe()

    def close(self) -> None:
        self.inner.close()


class _FingerRecorder(threading.Thread):
    def __init__(self, finger: str, uri: str, folder: Path, poll_s: float):
        super().__init__(name=f"record-{finger}", daemon=True)
        self.finger, self.uri, self.poll_s = finger, uri, poll_s
        self.folder = folder
        (folder / "processed_images").mkdir(parents=True, exist_ok=True)
        self._fh = open(folder / "targets.csv", "w", newline="")  # noqa: SIM115 - closed in run()
        self._csv = csv.writer(self._fh)
        self._csv.writerow(TARGETS_COLUMNS)
        self.last_index = -1
        self.last_n = None
        self.written = 0
        self.missed = 0  # frames the node processed and dropped from its buffer before we fetched them
        self.cpu_s = 0.0  # this thread's CPU time: fetching, decoding, encoding and writing
        self.error: Optional[str] = None
        self.halt = threading.Event()

    def _fetch(self, node) -> int:
        t0 = time.thread_time()
        try:
            return self._fetch_and_write(node)
        finally:
            self.cpu_s += time.thread_time() - t0

    def _fetch_and_write(self, node) -> int:
        items = node.frames(self.last_index, 120)
        for item in items:
            index, n = int(item["frame_index"]), int(item["processed_n"])
            if self.last_n is not None and n > self.last_n + 1:
                self.missed += n - self.last_n - 1
            self.last_n = n
            name = f"image_{index}.png"
            cv2.imwrite(str(self.folder / "processed_images" / name), image_from_payload(item), PNG)
            self._csv.writerow((name, repr(float(item["capture_time_s"])), index))
            self.last_index = index
            self.written += 1
        return len(items)

    def run(self) -> None:
        try:
            with Pyro5.api.Proxy(self.uri) as node:
                node._pyroTimeout = 2.0
                while True:
                    halting = self.halt.is_set()
                    try:
                        n = self._fetch(node)
                    except Pyro5.errors.CommunicationError as exc:
                        # a node that died and came back keeps its URI: try again next poll
                        self.error = f"{self.uri}: {exc}"
                        node._pyroRelease()
                        n = 0
                    if halting:
                        break
                    if n < 120:
                        self.halt.wait(self.poll_s)
        finally:
            self._fh.close()


class FrameRecorder:
    """One thread per node fetching every processed frame into ``folder/frames/<finger>/``."""

    def __init__(self, folder: Path, node_uris: dict, poll_s: float = 0.25):
        self.folder = Path(folder)
        self._threads = {f: _FingerRecorder(f, uri, self.folder / "frames" / f, poll_s)
                         for f, uri in node_uris.items()}

    def start(self) -> FrameRecorder:
        for t in self._threads.values():
            t.start()
        return self

    def written(self) -> dict:
        """Frames written so far, per finger."""
        return {f: t.written for f, t in self._threads.items()}

    def close(self) -> dict:
        """Fetch what is left, stop, and return what was kept per finger."""
        for t in self._threads.values():
            t.halt.set()
        for t in self._threads.values():
            t.join(5.0)
        return {f: {"frames": t.written, "missed": t.missed, "last_error": t.error,
                    "cpu_ms_per_frame": 1e3 * t.cpu_s / t.written if t.written else None}
                for f, t in self._threads.items()}

    def __enter__(self) -> FrameRecorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


def save_references(folder: Path, trial: str, payloads: dict) -> None:
    """Each node's no-contact reference as the trial captured it: ``references/<finger>/<trial>.png``."""
    for finger, payload in payloads.items():
        out = Path(folder) / "references" / finger
        out.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out / f"{trial or 'untitled'}.png"), image_from_payload(payload))


class RunRecording:
    """What ``--record`` adds to a live run: the command log, the frame recorder, the references."""

    def __init__(self, run_folder: Path, clock: Callable[[], float]):
        self.folder = Path(run_folder) / "record"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.commands = CommandLog(self.folder / "commands.jsonl", clock)
        self._recorder: Optional[subprocess.Popen] = None

    def wrap(self, hand: Hand, arm: Arm) -> tuple[Hand, Arm]:
        (self.folder / "hand.json").write_text(json.dumps({"limits_ticks": list(hand.limits_ticks)}))
        return RecordingHand(hand, self.commands), RecordingArm(arm, self.commands)

    def start_frames(self, node_uris: dict) -> None:
        """The nodes' settings in ``nodes.json``, and the frame recorder's process started."""
        nodes = {}
        for finger, uri in node_uris.items():
            with Pyro5.api.Proxy(uri) as node:
                node._pyroTimeout = 5.0
                info = node.info()
            nodes[finger] = {"uri": uri, "processing": info["config"]["processing"],
                             "model": info["config"].get("model"), "has_reference": info["has_reference"]}
        (self.folder / "nodes.json").write_text(json.dumps(nodes, indent=2))
        from control_pc.launcher import _child_setup, interrupts_deferred

        parent = os.getpid()
        args = [f"{f}={uri}" for f, uri in node_uris.items()]
        with open(self.folder / "recorder.log", "ab") as out, interrupts_deferred():
            self._recorder = subprocess.Popen(
                [sys.executable, "-m", "control_pc.replay.record", str(self.folder), *args],
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                preexec_fn=(lambda: _child_setup(parent)) if os.name == "posix" else None)

    def close(self) -> dict:
        kept = {}
        if self._recorder is not None:
            self._recorder.send_signal(signal.SIGTERM)  # it fetches what is left, then writes frames.json
            try:
                self._recorder.wait(15)
            except subprocess.TimeoutExpired:
                self._recorder.kill()
                self._recorder.wait(5)
            try:
                kept = json.loads((self.folder / "frames.json").read_text())
            except (OSError, json.JSONDecodeError) as exc:
                log.error("record: the frame recorder left no account of its frames (%s); see %s",
                          exc, self.folder / "recorder.log")
        self.commands.close()
        summary = {"frames": kept, "commands": self.commands.n}
        (self.folder / "recorded.json").write_text(json.dumps(summary, indent=2))
        for finger, k in kept.items():
            if k["missed"]:
                log.warning("record: %d frames of '%s' left its node's buffer before they were fetched",
                            k["missed"], finger)
        return summary


def main(argv: Optional[list] = None) -> int:
    """The frame recorder's process: ``python -m control_pc.replay.record FOLDER FINGER=URI ...``
    records until SIGTERM or SIGINT, then writes ``FOLDER/frames.json``."""
    argv = sys.argv[1:] if argv is None else argv
    folder, pairs = Path(argv[0]), argv[1:]
    uris = dict(pair.split("=", 1) for pair in pairs)
    logging.basicConfig(level="INFO", format="%(asctime)s %(levelname)-7s %(name)s: %(message)s")
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    recorder = FrameRecorder(folder, uris).start()
    while not done.wait(0.5):
        pass
    kept = recorder.close()
    (folder / "frames.json").write_text(json.dumps(kept, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
