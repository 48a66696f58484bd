"""A small SoftHand device emulator on the far end of a pseudo-terminal (a test helper).

It parses frames by length, keeps a motor position that moves toward the reference while active,
and answers PING, GET_PARAM_LIST(11), GET_MEASUREMENTS, GET_CURRENTS and GET_CURR_AND_MEAS in the
layout ``control_pc.hardware.softhand`` assumes (limits: two big-endian int32, lower, upper). Like
the firmware, it clamps the reference to its stored limits, resets the reference to the present
position on activation, and ignores frames with a bad checksum or another device's id.

Fault switches: ``silent`` (answer nothing), ``corrupt_checksum`` (the next reply has a wrong LRC),
``truncate_next_reply`` (the next reply loses its last bytes). To put 0x3A bytes in a payload, set
``position_ticks = 0x3A3A`` (14906) or limits such as ``(0x3A, 0x3A3A)``.

Example::

    from tests.softhand_emulator import SoftHandEmulator
    from control_pc.hardware.softhand import SoftHand, SoftHandConfig
    with SoftHandEmulator(limits_ticks=(0, 16000)) as emu:
        with SoftHand(SoftHandConfig(port=emu.port)) as hand:
            hand.set_position(25000)     # 16000
        emu.inputs_received              # [(16000, 0)]
"""

from __future__ import annotations

import os
import select
import struct
import threading
import time
import tty

from control_pc.hardware.softhand import (
    ACTIVATE_ON,
    CMD_ACTIVATE,
    CMD_GET_CURR_AND_MEAS,
    CMD_GET_CURRENTS,
    CMD_GET_MEASUREMENTS,
    CMD_GET_PARAM_LIST,
    CMD_PING,
    CMD_SET_INPUTS,
    HEADER,
    PARAM_POSITION_LIMITS,
    encode_frame,
    lrc,
)


class SoftHandEmulator:
    """Use as ``with SoftHandEmulator() as emu:``; the client opens ``emu.port`` (the pty slave path)."""

    def __init__(self, device_id: int = 1, limits_ticks: tuple[int, int] = (0, 19000),
                 position_ticks: int = 0, speed_ticks_per_s: float = 40000.0, current_ma: int = 0) -> None:
        self.device_id = device_id
        self.limits_ticks = limits_ticks
        self.speed_ticks_per_s = speed_ticks_per_s
        self.current_ma = current_ma
        # fault switches
        self.silent = False
        self.corrupt_checksum = False
        self.truncate_next_reply = False
        # what arrived
        self.received: list[tuple[int, bytes]] = []  # (cmd, payload) of every valid frame for this device
        self.inputs_received: list[tuple[int, int]] = []
        self.activations: list[int] = []
        self.bad_frames = 0
        self.active = False

        self._lock = threading.Lock()
        self._position = float(position_ticks)
        self._reference = float(position_ticks)
        self._last_s = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.master_fd)
        tty.setraw(self.slave_fd)
        self.port = os.ttyname(self.slave_fd)

    # -- state the tests read and set --

    @property
    def position_ticks(self) -> int:
        with self._lock:
            self._advance()
            return int(round(self._position))

    @position_ticks.setter
    def position_ticks(self, value: int) -> None:
        with self._lock:
            self._position = float(value)
            if not self.active:
                self._reference = float(value)

    @property
    def reference_ticks(self) -> int:
        with self._lock:
            return int(round(self._reference))

    def wait_until(self, predicate, timeout_s: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.005)
        return predicate()

    # -- life cycle --

    def start(self) -> SoftHandEmulator:
        self._thread = threading.Thread(target=self._run, name="softhand-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> SoftHandEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the device --

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._last_s = now - self._last_s, now
        if self.active:
            step = self.speed_ticks_per_s * dt
            error = self._reference - self._position
            self._position += max(-step, min(step, error))

    def _run(self) -> None:
        buffer = bytearray()
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master_fd], [], [], 0.005)
            with self._lock:
                self._advance()
            if not ready:
                continue
            try:
                buffer += os.read(self.master_fd, 4096)
            except OSError:
                return
            while len(buffer) >= 4:
                if buffer[:2] != HEADER:  # resynchronise, as the firmware's receive state machine does
                    del buffer[0]
                    continue
                n = buffer[3]
                if len(buffer) < 4 + n:
                    break
                frame = bytes(buffer[: 4 + n])
                del buffer[: 4 + n]
                self._handle(frame)

    def _handle(self, frame: bytes) -> None:
        device_id, body = frame[2], frame[4:]
        if len(body) < 2 or lrc(body[:-1]) != body[-1]:
            self.bad_frames += 1
            return
        if device_id not in (self.device_id, 0):
            return
        cmd, payload = body[0], bytes(body[1:-1])
        self.received.append((cmd, payload))
        with self._lock:
            self._advance()
            reply = self._execute(cmd, payload)
        if reply is not None and not self.silent:
            self._reply(cmd, reply)

    def _execute(self, cmd: int, payload: bytes) -> bytes | None:
        lo, hi = self.limits_ticks
        position = int(round(self._position))
        if cmd == CMD_PING:
            return b""
        if cmd == CMD_GET_PARAM_LIST:
            if payload == struct.pack(">H", PARAM_POSITION_LIMITS):
                return struct.pack(">ii", lo, hi)
            return None
        if cmd == CMD_ACTIVATE and len(payload) == 1:
            self.activations.append(payload[0])
            self.active = payload[0] == ACTIVATE_ON
            if self.active:
                self._reference = self._position
            return None
        if cmd == CMD_SET_INPUTS and len(payload) == 4:
            first, second = struct.unpack(">hh", payload)
            self.inputs_received.append((first, second))
            self._reference = float(min(max(first, lo), hi))
            return None
        if cmd == CMD_GET_MEASUREMENTS:
            return struct.pack(">3h", position, 0, 0)
        if cmd == CMD_GET_CURRENTS:
            return struct.pack(">2h", self.current_ma, 0)
        if cmd == CMD_GET_CURR_AND_MEAS:
            return struct.pack(">5h", self.current_ma, 0, position, 0, 0)
        return None

    def _reply(self, cmd: int, payload: bytes) -> None:
        frame = bytearray(encode_frame(self.device_id, cmd, payload))
        if self.corrupt_checksum:
            self.corrupt_checksum = False
            frame[-1] ^= 0xFF
        if self.truncate_next_reply:
            self.truncate_next_reply = False
            frame = frame[:-2]
        os.write(self.master_fd, bytes(frame))
