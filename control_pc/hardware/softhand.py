"""The Pisa/IIT SoftHand over its qbrobotics serial protocol (pyserial, USB-RS485, 2,000,000 baud 8N1).

Wire format, the same in both directions::

    ':' ':' ID N CMD payload... LRC      N = len(CMD + payload) + 1,  LRC = XOR of CMD and payload

Replies are framed by length (header, id, N, then exactly N bytes), never by searching for ':',
because payload bytes (positions, limits, the LRC itself) may equal 0x3A.

Commands used: PING 0, GET_PARAM_LIST 12, ACTIVATE 128 (payload 3 on, 0 off; no reply),
SET_INPUTS 130 (two big-endian int16, the hand uses the first; no reply), GET_MEASUREMENTS 132
(big-endian int16 positions, the first is the motor), GET_CURRENTS 133 (big-endian int16 mA, the
first is the motor), GET_CURR_AND_MEAS 134 (the currents, then the positions).

**Assumed layout of the position limits (parameter 11).** The layout of GET_PARAM_LIST differs
between firmware versions; this module assumes the simplest one: the request payload is the
parameter index as a big-endian uint16 (``00 0B``), and the reply payload carries the limits as two
big-endian int32, ``lower, upper``, in encoder ticks. A firmware that answers with the whole
parameter table instead needs a different ``LIMITS_REQUEST_PAYLOAD`` and ``parse_limits_reply``
(both below, nothing else depends on the layout); the test emulator (``tests/softhand_emulator.py``)
implements the layout assumed here. If the limits cannot be read, ``SoftHandConfig.limits_ticks``
is used instead (and the log says so).

Example (real hand)::

    from control_pc.hardware.softhand import SoftHand, SoftHandConfig
    with SoftHand(SoftHandConfig(port="/dev/ttyUSB0")) as hand:
        hand.activate()                  # the reference becomes the present position
        hand.set_position(8000)          # clamped to the limits the hand reports; returns what was sent
        hand.position_ticks(), hand.current_ma()

Example (no hardware: the test emulator on a pseudo-terminal, run from the repository root)::

    from tests.softhand_emulator import SoftHandEmulator
    with SoftHandEmulator(limits_ticks=(0, 16000)) as emu, SoftHand(SoftHandConfig(port=emu.port)) as hand:
        hand.limits_ticks                # (0, 16000), read from the device
        hand.set_position(25000)         # 16000

Wire-format helpers without a port::

    encode_frame(1, CMD_PING)            # b'::\\x01\\x02\\x00\\x00'
    decode_frame(b'::\\x01\\x02\\x00\\x00').cmd   # 0
"""

from __future__ import annotations

import io
import logging
import math
import struct
import threading
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional

import serial

from control_pc.hardware.base import Hand, HandTimeoutError, HardwareError

log = logging.getLogger(__name__)

HEADER = b"::"
BROADCAST_ID = 0

CMD_PING = 0
CMD_GET_PARAM_LIST = 12
CMD_ACTIVATE = 128
CMD_SET_INPUTS = 130
CMD_GET_MEASUREMENTS = 132
CMD_GET_CURRENTS = 133
CMD_GET_CURR_AND_MEAS = 134

COMMAND_NAMES = {
    CMD_PING: "PING",
    CMD_GET_PARAM_LIST: "GET_PARAM_LIST",
    CMD_ACTIVATE: "ACTIVATE",
    CMD_SET_INPUTS: "SET_INPUTS",
    CMD_GET_MEASUREMENTS: "GET_MEASUREMENTS",
    CMD_GET_CURRENTS: "GET_CURRENTS",
    CMD_GET_CURR_AND_MEAS: "GET_CURR_AND_MEAS",
}

ACTIVATE_ON = 3  # both motor channels on
ACTIVATE_OFF = 0
PARAM_POSITION_LIMITS = 11
LIMITS_REQUEST_PAYLOAD = struct.pack(">H", PARAM_POSITION_LIMITS)
CURRENTS_IN_CURR_AND_MEAS = 2  # GET_CURR_AND_MEAS: this many int16 currents come before the positions
INT16_RANGE = (-32768, 32767)


class HandProtocolError(HardwareError):
    """The hand answered, but the reply is garbled: bad header, short, wrong checksum, id or command."""


class Frame(NamedTuple):
    device_id: int
    cmd: int
    payload: bytes


# -- wire format (pure functions) ----------------------------------------------------------------


def command_name(cmd: int) -> str:
    return COMMAND_NAMES.get(cmd, f"command {cmd}")


def lrc(data: bytes) -> int:
    """XOR of every byte (the checksum over CMD and payload)."""
    value = 0
    for byte in data:
        value ^= byte
    return value


def encode_frame(device_id: int, cmd: int, payload: bytes = b"") -> bytes:
    """``b'::' + ID + N + CMD + payload + LRC``, with N = len(CMD + payload) + 1.

    >>> encode_frame(1, CMD_ACTIVATE, bytes([ACTIVATE_ON])).hex(" ")
    '3a 3a 01 03 80 03 83'
    """
    if not 0 <= device_id <= 255:
        raise ValueError(f"device id {device_id} is not in 0..255")
    if not 0 <= cmd <= 255:
        raise ValueError(f"command {cmd} is not in 0..255")
    body = bytes([cmd]) + bytes(payload)
    if len(body) + 1 > 255:
        raise ValueError(f"payload of {len(payload)} bytes does not fit one frame (at most 253)")
    return HEADER + bytes([device_id, len(body) + 1]) + body + bytes([lrc(body)])


def read_frame(read: Callable[[int], bytes], *, port: str, command: str,
               expected_id: Optional[int] = None, expected_cmd: Optional[int] = None) -> Frame:
    """Read one frame through ``read(n)`` (``serial.Serial.read``: up to n bytes, fewer on timeout).

    Framed by length: 2 header bytes, the id, N, then exactly N bytes (CMD, payload, LRC); the bytes
    of the payload are never searched. Raises ``HandTimeoutError`` when nothing at all arrives and
    ``HandProtocolError`` for a wrong header, a short frame, a bad checksum or an unexpected id or
    command; both name ``port`` and ``command`` (the request being answered).
    """
    where = f"hand on {port}: reply to {command}"
    head = read(4)
    if not head:
        raise HandTimeoutError(f"{where}: no answer (the device is silent)")
    prefix = head[:2]
    if prefix != HEADER[: len(prefix)]:
        raise HandProtocolError(f"{where}: garbled header {head.hex(' ')} (expected 3a 3a ID N)")
    if len(head) < 4:
        raise HandProtocolError(f"{where}: short reply, only {len(head)} header bytes ({head.hex(' ')})")
    device_id, n = head[2], head[3]
    if n < 2:
        raise HandProtocolError(f"{where}: length byte N={n} is too small (at least CMD and LRC)")
    body = read(n)
    if len(body) < n:
        raise HandProtocolError(f"{where}: short reply, {len(body)} of {n} bytes after the header "
                                f"({(head + body).hex(' ')})")
    cmd, payload, checksum = body[0], body[1:-1], body[-1]
    expected_lrc = lrc(body[:-1])
    if checksum != expected_lrc:
        raise HandProtocolError(f"{where}: bad checksum 0x{checksum:02x} (expected 0x{expected_lrc:02x}) "
                                f"in {(head + body).hex(' ')}")
    if expected_id is not None and device_id != expected_id:
        raise HandProtocolError(f"{where}: came from device id {device_id}, expected {expected_id}")
    if expected_cmd is not None and cmd != expected_cmd:
        raise HandProtocolError(f"{where}: answers {command_name(cmd)}, "
                                f"expected {command_name(expected_cmd)}")
    return Frame(device_id, cmd, bytes(payload))


def decode_frame(data: bytes, *, port: str = "<bytes>", command: str = "?",
                 expected_id: Optional[int] = None, expected_cmd: Optional[int] = None) -> Frame:
    """``read_frame`` over a complete frame held in memory; trailing bytes are an error."""
    stream = io.BytesIO(bytes(data))
    frame = read_frame(stream.read, port=port, command=command, expected_id=expected_id,
                       expected_cmd=expected_cmd)
    rest = stream.read()
    if rest:
        raise HandProtocolError(f"hand on {port}: reply to {command}: {len(rest)} bytes after the frame")
    return frame


def encode_int16s(*values: int) -> bytes:
    for value in values:
        if not INT16_RANGE[0] <= value <= INT16_RANGE[1]:
            raise ValueError(f"{value} does not fit a signed 16-bit field")
    return struct.pack(f">{len(values)}h", *values)


def decode_int16s(payload: bytes, *, port: str = "<bytes>", command: str = "?",
                  at_least: int = 1) -> list[int]:
    """Big-endian signed 16-bit values; the payload must hold at least ``at_least`` of them."""
    if len(payload) % 2 or len(payload) < 2 * at_least:
        raise HandProtocolError(f"hand on {port}: reply to {command}: payload of {len(payload)} bytes is not "
                                f"at least {at_least} big-endian int16 values ({payload.hex(' ')})")
    return list(struct.unpack(f">{len(payload) // 2}h", payload))


def parse_limits_reply(payload: bytes, *, port: str = "<bytes>") -> tuple[int, int]:
    """Position limits from the reply to GET_PARAM_LIST(11): two big-endian int32, ``lower, upper``.

    This is the layout assumed by this module (see the module docstring); adapt it here for a
    firmware that lays the parameter out differently.
    """
    where = f"hand on {port}: reply to GET_PARAM_LIST({PARAM_POSITION_LIMITS})"
    if len(payload) != 8:
        raise HandProtocolError(f"{where}: expected 8 bytes (two big-endian int32 limits), got "
                                f"{len(payload)} ({payload.hex(' ')})")
    lower, upper = struct.unpack(">ii", payload)
    if not (INT16_RANGE[0] <= lower < upper <= INT16_RANGE[1]):
        raise HandProtocolError(f"{where}: limits ({lower}, {upper}) are not lower < upper within int16")
    return lower, upper


# -- the hand ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SoftHandConfig:
    """How to reach the hand.

    ``port`` is anything ``serial.serial_for_url`` opens: ``/dev/ttyUSB0``, a pty path, ``loop://``.
    ``limits_ticks`` (lower, upper) is a fallback used only when the device does not report its
    limits; when it does, a given ``limits_ticks`` can only narrow them, never widen them.
    ``retries`` is how many times a request with a reply is re-sent after a timeout or garbled reply.
    """

    port: str
    baud: int = 2_000_000
    device_id: int = 1
    timeout_s: float = 0.05
    limits_ticks: Optional[tuple[int, int]] = None
    retries: int = 2
    exclusive: bool = True  # lock the port (posix flock) so a second process cannot share it

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port is empty; give the serial device, e.g. /dev/ttyUSB0")
        if self.baud <= 0:
            raise ValueError(f"baud {self.baud} must be positive (the SoftHand uses 2000000)")
        if not 1 <= self.device_id <= 255:
            raise ValueError(f"device_id {self.device_id} must be 1..255 "
                             f"(0 is broadcast; the hand is 1 by default)")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s {self.timeout_s} must be positive")
        if self.retries < 0:
            raise ValueError(f"retries {self.retries} must be >= 0")
        if self.limits_ticks is not None:
            lo, hi = self.limits_ticks
            if not (INT16_RANGE[0] <= lo < hi <= INT16_RANGE[1]):
                raise ValueError(f"limits_ticks {list(self.limits_ticks)} must be [lower, upper] with "
                                 f"lower < upper within int16")


class SoftHand(Hand):
    """The real SoftHand. One lock owns the port; every request flushes stale input first.

    ``serial_port`` may be an already-open pyserial object (then ``config.port`` only names it in
    messages); otherwise the port is opened with ``serial.serial_for_url``. At start-up the hand is
    pinged and its position limits are read (parameter 11).
    """

    name = "softhand"

    def __init__(self, config: SoftHandConfig, serial_port: Optional[serial.SerialBase] = None) -> None:
        self.config = config
        self.port = config.port
        self._lock = threading.RLock()
        self._serial = serial_port if serial_port is not None else self._open()
        self._active = False
        try:
            self.ping()
            self._limits = self._startup_limits()
        except BaseException:
            self._serial.close()
            raise
        log.info("hand on %s (id %d): limits %s ticks", self.port, config.device_id, self._limits)

    def __repr__(self) -> str:
        return f"SoftHand(port={self.port!r}, id={self.config.device_id}, limits_ticks={self._limits})"

    # -- Hand interface --

    @property
    def limits_ticks(self) -> tuple[int, int]:
        return self._limits

    @property
    def active(self) -> bool:
        return self._active

    def activate(self) -> None:
        """Set the reference to the present position, then power the motor (so it does not jump)."""
        with self._lock:
            present_ticks = self.clamp(self.position_ticks())
            self._send(CMD_SET_INPUTS, encode_int16s(present_ticks, 0))
            self._send(CMD_ACTIVATE, bytes([ACTIVATE_ON]))
            self._active = True

    def deactivate(self) -> None:
        with self._lock:
            self._send(CMD_ACTIVATE, bytes([ACTIVATE_OFF]))
            self._active = False

    def set_position(self, position_ticks: float) -> int:
        """Send the reference, clamped to ``limits_ticks``; returns the value sent."""
        if not math.isfinite(float(position_ticks)):
            raise ValueError(f"hand on {self.port}: position {position_ticks} is not a finite number")
        sent_ticks = self.clamp(position_ticks)
        self._send(CMD_SET_INPUTS, encode_int16s(sent_ticks, 0))
        return sent_ticks

    def position_ticks(self) -> int:
        return self.measurements_ticks()[0]

    def current_ma(self) -> int:
        payload = self._request(CMD_GET_CURRENTS)
        return decode_int16s(payload, port=self.port, command="GET_CURRENTS")[0]

    def close(self) -> None:
        """Deactivate the motor (best effort) and close the port; safe to call twice."""
        with self._lock:
            if not self._serial.is_open:
                return
            try:
                self.deactivate()
            except HardwareError as exc:
                log.warning("hand on %s: could not deactivate before closing: %s", self.port, exc)
            finally:
                self._serial.close()

    # -- more of the device --

    def ping(self) -> None:
        """Raises ``HandTimeoutError`` (naming the port and the likely fix) if the hand does not answer."""
        self._request(CMD_PING)

    def read_limits(self) -> tuple[int, int]:
        """The (lower, upper) position limits stored in the device (parameter 11)."""
        payload = self._request(CMD_GET_PARAM_LIST, LIMITS_REQUEST_PAYLOAD)
        return parse_limits_reply(payload, port=self.port)

    def measurements_ticks(self) -> list[int]:
        """Every position the device reports; the first is the motor."""
        payload = self._request(CMD_GET_MEASUREMENTS)
        return decode_int16s(payload, port=self.port, command="GET_MEASUREMENTS")

    def current_and_position(self) -> tuple[int, int]:
        """``(current_ma, position_ticks)`` of the motor from one GET_CURR_AND_MEAS request."""
        payload = self._request(CMD_GET_CURR_AND_MEAS)
        values = decode_int16s(payload, port=self.port, command="GET_CURR_AND_MEAS",
                               at_least=CURRENTS_IN_CURR_AND_MEAS + 1)
        return values[0], values[CURRENTS_IN_CURR_AND_MEAS]

    # -- internals --

    def _open(self) -> serial.SerialBase:
        cfg = self.config
        try:
            return serial.serial_for_url(cfg.port, baudrate=cfg.baud, timeout=cfg.timeout_s,
                                         write_timeout=max(cfg.timeout_s, 0.5), exclusive=cfg.exclusive)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"hand on {cfg.port}: cannot open the port ({exc}); is the USB-RS485 adapter "
                                f"plugged in, the path right, and your user in the dialout group?") from exc

    def _startup_limits(self) -> tuple[int, int]:
        fallback = self.config.limits_ticks
        try:
            device = self.read_limits()
        except HardwareError as exc:
            if fallback is None:
                raise HardwareError(
                    f"{exc}; could not read the position limits (parameter 11). If this firmware lays out "
                    f"GET_PARAM_LIST differently, set limits_ticks in the hand's config (or adapt "
                    f"softhand.parse_limits_reply)") from exc
            log.warning("hand on %s: could not read its position limits (%s); using limits_ticks %s from "
                        "the config instead", self.port, exc, tuple(fallback))
            return int(fallback[0]), int(fallback[1])
        if fallback is None:
            return device
        narrowed = (max(device[0], int(fallback[0])), min(device[1], int(fallback[1])))
        if narrowed[0] >= narrowed[1]:
            raise HardwareError(f"hand on {self.port}: config limits_ticks {tuple(fallback)} do not overlap "
                                f"the device's limits {device}; fix limits_ticks in the hand's config")
        if narrowed != device:
            log.info("hand on %s: device limits %s narrowed to %s by the config", self.port, device, narrowed)
        return narrowed

    def _write(self, cmd: int, payload: bytes) -> None:
        frame = encode_frame(self.config.device_id, cmd, payload)
        try:
            self._serial.reset_input_buffer()
            self._serial.write(frame)
            self._serial.flush()
        except (serial.SerialException, OSError) as exc:
            raise HardwareError(f"hand on {self.port}: sending {command_name(cmd)} failed ({exc}); "
                                f"is the USB-RS485 adapter still plugged in?") from exc

    def _send(self, cmd: int, payload: bytes = b"") -> None:
        """A command without a reply."""
        with self._lock:
            self._write(cmd, payload)

    def _request(self, cmd: int, payload: bytes = b"") -> bytes:
        """A command with a reply; re-sent up to ``config.retries`` times. Returns the reply payload."""
        name = command_name(cmd)
        tries = self.config.retries + 1
        last: Optional[HardwareError] = None
        for attempt in range(tries):
            with self._lock:
                self._write(cmd, payload)
                try:
                    return read_frame(self._serial.read, port=self.port, command=name,
                                      expected_id=self.config.device_id, expected_cmd=cmd).payload
                except (HandTimeoutError, HandProtocolError) as exc:
                    last = exc
                    log.debug("hand on %s: %s (try %d of %d)", self.port, exc, attempt + 1, tries)
                except (serial.SerialException, OSError) as exc:
                    raise HardwareError(f"hand on {self.port}: reading the reply to {name} failed ({exc}); "
                                        f"is the USB-RS485 adapter still plugged in?") from exc
        cfg = self.config
        tries_text = "1 try" if tries == 1 else f"{tries} tries"
        detail = f"{last} ({tries_text}, {cfg.timeout_s * 1000:.0f} ms timeout each)"
        if isinstance(last, HandTimeoutError):
            raise HandTimeoutError(f"{detail}; is the hand powered, on {cfg.port} at {cfg.baud} baud, with "
                                   f"device id {cfg.device_id}?") from last
        raise HandProtocolError(f"{detail}; check the baud rate ({cfg.baud}), the device id "
                                f"({cfg.device_id}) and that no other program uses {cfg.port}") from last
