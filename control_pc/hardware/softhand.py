"""The Pisa/IIT SoftHand over its qbrobotics serial protocol (pyserial, USB-RS485, 2,000,000 baud 8N1).

The protocol as the SoftHand firmware (NMMI/SoftHandPRO-and-Generic-FW-PSoC5, ``src/command_processing.c``)
and the vendor's C API (NMMI/qbAPI, ``src/qbmove_communications.cpp``) implement it; ``docs/softhand.md``
has the details. Frames, both directions::

    ':' ':' ID N CMD payload... LRC      N = len(CMD + payload) + 1,  LRC = XOR of CMD and payload

Ordinary replies are framed by length, never by searching for ':' (payload bytes may be 0x3A).

Commands used: PING 0 (answers ``[0, 0]``); GET_PARAM_LIST 12 with index 0 (answers the parameter
table); GET_INFO 6 (answers raw text); GET_MEASUREMENTS 132, GET_CURRENTS 133, GET_CURR_AND_MEAS 134
(big-endian int16); ACTIVATE 128 and SET_INPUTS 130 (no reply). SET_INPUTS is ignored when its value
equals the previous SET_INPUTS. Written only by ``write_position_limits`` (a person asks for it by
name): GET_PARAM_LIST with the limits' index (a parameter write, no reply) and STORE_PARAMS 3.

Start-up sends PING, GET_PARAM_LIST(0) and GET_INFO(0), nothing else; it never writes a parameter.

Example (real hand)::

    from control_pc.hardware.softhand import SoftHand, SoftHandConfig
    with SoftHand(SoftHandConfig(port="/dev/ttyUSB0")) as hand:
        hand.describe()                  # firmware, limits (from the parameter table), position, current
        hand.activate()                  # the reference becomes the present position
        hand.set_position(8000)          # clamped to the limits; returns what was sent

Example (no hardware: the firmware-faithful emulator on a pseudo-terminal, from the repository root)::

    from tests.softhand_emulator import SoftHandEmulator
    with SoftHandEmulator(limits_ticks=(0, 16000)) as emu, SoftHand(SoftHandConfig(port=emu.port)) as hand:
        hand.limits_ticks                # (0, 16000), read from the parameter table
        hand.set_position(25000)         # 16000

Wire-format helpers without a port::

    encode_frame(1, CMD_PING)            # b'::\\x01\\x02\\x00\\x00'
    decode_frame(b'::\\x01\\x02\\x00\\x00').cmd   # 0
"""

from __future__ import annotations

import io
import logging
import math
import os
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional

import serial

from control_pc.hardware.base import Hand, HandTimeoutError, HardwareError

log = logging.getLogger(__name__)

HEADER = b"::"
BROADCAST_ID = 0

CMD_PING = 0
CMD_STORE_PARAMS = 3
CMD_GET_INFO = 6
CMD_GET_PARAM_LIST = 12
CMD_ACTIVATE = 128
CMD_SET_INPUTS = 130
CMD_GET_MEASUREMENTS = 132
CMD_GET_CURRENTS = 133
CMD_GET_CURR_AND_MEAS = 134

COMMAND_NAMES = {
    CMD_PING: "PING",
    CMD_STORE_PARAMS: "STORE_PARAMS",
    CMD_GET_INFO: "GET_INFO",
    CMD_GET_PARAM_LIST: "GET_PARAM_LIST",
    CMD_ACTIVATE: "ACTIVATE",
    CMD_SET_INPUTS: "SET_INPUTS",
    CMD_GET_MEASUREMENTS: "GET_MEASUREMENTS",
    CMD_GET_CURRENTS: "GET_CURRENTS",
    CMD_GET_CURR_AND_MEAS: "GET_CURR_AND_MEAS",
}

ACTIVATE_ON = 3  # both motor channels on (as qbAPI's commActivate sends it)
ACTIVATE_OFF = 0
ACK_OK, ACK_ERROR = 1, 0
INFO_ALL = 0
PARAM_TABLE_INDEX = 0  # GET_PARAM_LIST index 0 reads the table; any other index WRITES parameter index-1
PARAM_BYTE_SLOT = 50  # commands.h: bytes per parameter slot in the table
PARAM_MENU_SLOT = 150  # commands.h: bytes per menu in the table
MAX_MENUS = 32  # more menus than any firmware has: a table claiming more is garbage
LIMITS_PARAM_NAME = "Pos. limits"  # "Pos. limits [inf, sup]:", parameter 11 of the SoftHand firmware
LIMIT_FLAG_PARAM_NAME = "Pos. limit active"
CONTROL_MODE_PARAM_NAME = "Control mode"
INPUT_MODE_PARAM_NAME = "Input mode"
DEVICE_ID_PARAM_NAME = "Device ID"
POSITION_CONTROL_MODES = ("Position", "Position and Current")  # SET_INPUTS is a position in these
USB_INPUT_MODE = "Usb"  # INPUT_MODE_EXTERNAL: SET_INPUTS drives the motor
# commands.h TYPE_*: struct format of one item
PARAM_TYPE_FORMATS = {0: "B", 1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d", 9: "B"}
TYPE_FLAG, TYPE_INT32, TYPE_STRING = 0, 5, 9
CURRENTS_IN_CURR_AND_MEAS = 2  # GET_CURR_AND_MEAS: this many int16 currents come before the positions
INT16_RANGE = (-32768, 32767)
TABLE_TIMEOUT_S = 1.0  # the whole table (about 3 kB, 15 ms at 2 Mbaud) must arrive within this
INFO_FIRST_BYTE_S = 0.5  # GET_INFO: wait this long for the text to start (qbAPI waits 200 ms)
INFO_GAP_S = 0.05  # GET_INFO: the text has ended after this long without a byte (as qbAPI reads it)
INFO_MAX_BYTES = 8192
STORE_TIMEOUT_S = 2.0  # STORE_PARAMS writes the EEPROM before it answers (qbAPI waits 1 s)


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




# -- the parameter table (pure functions) --------------------------------------------------------


class ParamSlot(NamedTuple):
    """One parameter of the table: ``index`` (1-based, as GET_PARAM_LIST counts), its ``name`` (without
    the ``"N - "`` prefix), ``type`` (commands.h TYPE_*), ``values``, and for a flag its menu ``choice``."""

    index: int
    name: str
    type: int
    values: tuple
    choice: str = ""


def table_length(num_params: int, length_byte: int) -> tuple[int, int]:
    """``(packet_length, num_menus)`` of a table from its parameter count and its truncated length byte.

    The firmware sends ``packet_length = 50 * params + 150 * menus + 50`` but writes only its low byte
    as N. ``150 * menus`` is distinct modulo 256 for every menu count below 128, so the count of menus,
    and with it the length, follows from the low byte.

    >>> table_length(36, (50 * 36 + 150 * 8 + 50) & 0xFF)
    (3050, 8)
    """
    for num_menus in range(MAX_MENUS + 1):
        length = PARAM_BYTE_SLOT * num_params + PARAM_MENU_SLOT * num_menus + PARAM_BYTE_SLOT
        if length & 0xFF == length_byte:
            return length, num_menus
    raise ValueError(f"length byte {length_byte} fits no table of {num_params} parameters and at most "
                     f"{MAX_MENUS} menus")


def parse_param_table(packet: bytes, *, port: str = "<bytes>") -> dict[str, ParamSlot]:
    """The parameters of a table packet (``[12, params, slots..., menus..., LRC]``), keyed by name.

    Each 50-byte slot at ``2 + 50 * i``: type, item count, the items big-endian, then the text
    ``"<i+1> - <name>"`` (for a flag, followed by its menu choice), NUL-terminated; the layout the
    vendor's qbadmin reads.
    """
    where = f"hand on {port}: parameter table"
    if len(packet) < 2 + PARAM_BYTE_SLOT or packet[0] != CMD_GET_PARAM_LIST:
        raise HandProtocolError(f"{where}: not a table ({len(packet)} bytes, starts {packet[:4].hex(' ')})")
    if lrc(packet[:-1]) != packet[-1]:
        raise HandProtocolError(f"{where}: bad checksum 0x{packet[-1]:02x} (expected "
                                f"0x{lrc(packet[:-1]):02x}) over {len(packet)} bytes")
    num_params = packet[1]
    slots: dict[str, ParamSlot] = {}
    for i in range(num_params):
        slot = packet[2 + PARAM_BYTE_SLOT * i: 2 + PARAM_BYTE_SLOT * (i + 1)]
        kind, count = slot[0], slot[1]
        fmt = PARAM_TYPE_FORMATS.get(kind)
        if fmt is None:
            raise HandProtocolError(f"{where}: parameter {i + 1} has unknown type {kind}")
        size = struct.calcsize(fmt) * count
        if 2 + size > PARAM_BYTE_SLOT:
            raise HandProtocolError(f"{where}: parameter {i + 1} claims {count} items of type {kind}, "
                                    f"more than its slot holds")
        values = struct.unpack(f">{count}{fmt}", slot[2: 2 + size])
        text = slot[2 + size:].split(b"\0", 1)[0].decode("ascii", errors="replace")
        number, sep, rest = text.partition(" - ")
        if not sep or not number.isdigit() or int(number) != i + 1:
            raise HandProtocolError(f"{where}: parameter {i + 1} is labelled {text!r}, not '{i + 1} - ...'")
        name, choice = rest, ""
        if kind == TYPE_FLAG and ":" in rest:
            name, _, choice = rest.partition(":")
            name, choice = name + ":", choice.strip()
        slots[name] = ParamSlot(i + 1, name, kind, values, choice)
    return slots


def find_param(slots: dict[str, ParamSlot], name_prefix: str) -> Optional[ParamSlot]:
    """The first parameter (by index) whose name starts with ``name_prefix`` (the first motor's)."""
    found = [slot for name, slot in slots.items() if name.startswith(name_prefix)]
    return min(found, key=lambda slot: slot.index) if found else None


def limits_slot(slots: dict[str, ParamSlot], *, port: str = "<bytes>") -> ParamSlot:
    """The position-limits parameter (two int32), whatever its values."""
    where = f"hand on {port}: parameter table"
    slot = find_param(slots, LIMITS_PARAM_NAME)
    if slot is None:
        raise HandProtocolError(f"{where}: no parameter named '{LIMITS_PARAM_NAME}...' "
                                f"(has: {', '.join(slots) or 'none'})")
    if slot.type != TYPE_INT32 or len(slot.values) != 2:
        raise HandProtocolError(f"{where}: parameter {slot.index} {slot.name!r} is type {slot.type} with "
                                f"{len(slot.values)} items, expected two int32")
    return slot


def limits_from_table(slots: dict[str, ParamSlot], *,
                      port: str = "<bytes>") -> tuple[ParamSlot, tuple[int, int]]:
    """The position-limits parameter and its ``(lower, upper)`` in ticks, which must be usable."""
    where = f"hand on {port}: parameter table"
    slot = limits_slot(slots, port=port)
    lower, upper = int(slot.values[0]), int(slot.values[1])
    if not (INT16_RANGE[0] <= lower < upper <= INT16_RANGE[1]):
        raise HandProtocolError(f"{where}: parameter {slot.index} {slot.name!r} is ({lower}, {upper}), not "
                                f"lower < upper within int16: the stored limits are broken; set them "
                                f"with 'farm hand PORT --set-limits LOWER UPPER --store'")
    return slot, (lower, upper)


def parse_info(text: str) -> dict[str, str]:
    """The ``key: value`` lines of GET_INFO's text (the first occurrence of each key)."""
    fields: dict[str, str] = {}
    for line in text.replace("\r", "").split("\n"):
        key, sep, value = line.partition(":")
        if sep and key.strip() and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    return fields


# -- the hand ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SoftHandConfig:
    """How to reach the hand.

    ``port`` is anything ``serial.serial_for_url`` opens: ``/dev/ttyUSB0``, a pty path, ``loop://``.
    ``limits_ticks`` (lower, upper) is a fallback used only when the device's parameter table cannot
    be read; when it can, a given ``limits_ticks`` can only narrow the device's limits, never widen
    them. ``retries`` is how many times a request with a reply is re-sent after a timeout or garbled
    reply (only reads are ever re-sent).
    """

    port: str
    baud: int = 2_000_000
    device_id: int = 1
    timeout_s: float = 0.05
    limits_ticks: Optional[tuple[int, int]] = None
    retries: int = 2
    exclusive: bool = True  # lock the port (posix flock) so a second process cannot share it
    low_latency: bool = True  # ASYNC_LOW_LATENCY and the FTDI latency timer at 1 ms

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


def latency_timer_path(port: str) -> Optional[str]:
    """The FTDI ``latency_timer`` file in sysfs for a ``/dev/ttyUSB*`` port (symlinks resolved)."""
    name = os.path.basename(os.path.realpath(port))
    path = f"/sys/bus/usb-serial/devices/{name}/latency_timer"
    return path if os.path.exists(path) else None


class SoftHand(Hand):
    """The real SoftHand. One lock owns the port; every request flushes stale input first.

    ``serial_port`` may be an already-open pyserial object (then ``config.port`` only names it in
    messages); otherwise the port is opened with ``serial.serial_for_url``. Start-up sets the port for
    low latency, pings, reads the parameter table (GET_PARAM_LIST index 0) for the limits and modes,
    and reads the info text (GET_INFO); it writes nothing to the device.

    Repeated references: the firmware ignores a SET_INPUTS equal to the previous one. Sending the same
    value every tick is therefore a no-op on the device (the hand holds; after a stall the firmware
    has made the stall point its reference, and only a changed value moves the motor again). The
    adapter keeps the firmware's last value in step: ``activate`` sends the present position, and the
    first reference after start-up, when the firmware's last value is unknown (0 after power-on, or
    what another program sent), is preceded by a neighbouring value so that it cannot be ignored.
    """

    name = "softhand"

    def __init__(self, config: SoftHandConfig, serial_port: Optional[serial.SerialBase] = None) -> None:
        self.config = config
        self.port = config.port
        self._lock = threading.RLock()
        self._serial = serial_port if serial_port is not None else self._open()
        self._active = False
        self._last_input_ticks: Optional[int] = None  # the firmware's last SET_INPUTS, None: unknown
        self.params: dict[str, ParamSlot] = {}
        self.info: dict[str, str] = {}
        self.info_text = ""
        self.limits_source = ""
        try:
            self.low_latency = self._set_low_latency() if config.low_latency else "not requested"
            self.ping()
            self._limits = self._startup_limits()
            self._read_startup_info()
        except BaseException:
            self._serial.close()
            raise
        log.info("hand on %s: id %d, %s; limits %s ticks (%s); low latency: %s", self.port,
                 config.device_id, self.identity(), self._limits, self.limits_source, self.low_latency)

    def __repr__(self) -> str:
        return f"SoftHand(port={self.port!r}, id={self.config.device_id}, limits_ticks={self._limits})"

    def identity(self) -> str:
        """What the device says it is: GET_INFO's firmware and device lines, or that it answered PING."""
        firmware, device = self.info.get("Firmware version"), self.info.get("Device")
        if firmware or device:
            return ", ".join(text for text in (firmware and f"firmware {firmware!r}",
                                               device and f"device {device!r}") if text)
        return "answers PING (no info text)"

    # -- Hand interface --

    @property
    def limits_ticks(self) -> tuple[int, int]:
        return self._limits

    @property
    def active(self) -> bool:
        return self._active

    def activate(self) -> None:
        """Set the reference to the present position, then power the motor (so it does not jump).

        ACTIVATE itself makes the present position the reference; the SET_INPUTS before it puts the
        firmware's last-value memory at the present position, so the next changed reference counts.
        """
        with self._lock:
            present_ticks = self.clamp(self.position_ticks())
            self._send(CMD_SET_INPUTS, encode_int16s(present_ticks, 0))
            self._last_input_ticks = present_ticks
            self._send(CMD_ACTIVATE, bytes([ACTIVATE_ON]))
            self._active = True

    def deactivate(self) -> None:
        with self._lock:
            self._send(CMD_ACTIVATE, bytes([ACTIVATE_OFF]))
            self._active = False

    def set_position(self, position_ticks: float) -> int:
        """Send the reference, clamped to ``limits_ticks``; returns the value sent (no reply comes)."""
        if not math.isfinite(float(position_ticks)):
            raise ValueError(f"hand on {self.port}: position {position_ticks} is not a finite number")
        sent_ticks = self.clamp(position_ticks)
        with self._lock:
            if self._last_input_ticks is None:
                neighbour = sent_ticks + 1 if sent_ticks < self._limits[1] else sent_ticks - 1
                self._send(CMD_SET_INPUTS, encode_int16s(neighbour, 0))
            self._send(CMD_SET_INPUTS, encode_int16s(sent_ticks, 0))
            self._last_input_ticks = sent_ticks
        return sent_ticks

    def position_ticks(self) -> int:
        return self.measurements_ticks()[0]

    def current_ma(self) -> int:
        payload = self._request(CMD_GET_CURRENTS)
        return decode_int16s(payload, port=self.port, command="GET_CURRENTS")[0]

    def describe(self) -> dict:
        """What a bring-up prints: the device as it identified itself, its limits, position, current."""
        current_ma, position_ticks = self.current_and_position()

        def choice(name: str) -> str:
            slot = find_param(self.params, name)
            return slot.choice if slot else "unknown"

        return {
            "name": self.name,
            "port": self.port,
            "device_id": self.config.device_id,
            "identity": self.identity(),
            "info": dict(self.info),
            "limits_ticks": list(self._limits),
            "limits_source": self.limits_source,
            "limit_active": choice(LIMIT_FLAG_PARAM_NAME),
            "control_mode": choice(CONTROL_MODE_PARAM_NAME),
            "input_mode": choice(INPUT_MODE_PARAM_NAME),
            "low_latency": self.low_latency,
            "position_ticks": position_ticks,
            "current_ma": current_ma,
        }

    def close(self, deactivate: bool = True) -> None:
        """Deactivate the motor (best effort; skipped with ``deactivate=False``) and close the port;
        safe to call twice."""
        with self._lock:
            if not self._serial.is_open:
                return
            try:
                if deactivate:
                    self.deactivate()
            except HardwareError as exc:
                log.warning("hand on %s: could not deactivate before closing: %s", self.port, exc)
            finally:
                self._serial.close()

    # -- more of the device --

    def ping(self) -> None:
        """Raises ``HandTimeoutError`` (naming the port and the likely fix) if the hand does not answer."""
        self._request(CMD_PING)

    def read_param_table(self) -> dict[str, ParamSlot]:
        """The parameter table (GET_PARAM_LIST index 0), read raw to its size and checked by its LRC."""
        tries = self.config.retries + 1
        last: Optional[HardwareError] = None
        for attempt in range(tries):
            with self._lock:
                self._write(CMD_GET_PARAM_LIST, struct.pack(">H", PARAM_TABLE_INDEX))
                try:
                    return parse_param_table(self._read_table(), port=self.port)
                except (HandTimeoutError, HandProtocolError) as exc:
                    last = exc
                    log.debug("hand on %s: %s (try %d of %d)", self.port, exc, attempt + 1, tries)
        assert last is not None
        raise type(last)(f"{last} ({tries} tries)") from last

    def read_limits(self) -> tuple[int, int]:
        """The (lower, upper) position limits the device clamps to, from the parameter table."""
        return limits_from_table(self.read_param_table(), port=self.port)[1]

    def read_info(self) -> str:
        """GET_INFO's text (raw, unframed: read until the line goes quiet)."""
        with self._lock:
            self._write(CMD_GET_INFO, struct.pack(">H", INFO_ALL))
            return self._read_until_quiet().decode("ascii", errors="replace")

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

    def write_position_limits(self, lower_ticks: int, upper_ticks: int, *, store: bool = False) -> dict:
        """WRITE the position limits to the device: only when a person asks for it by name.

        Sends GET_PARAM_LIST with the limits' own index (read from the table) and the two limits as
        big-endian int32: the firmware writes them to its working parameters (no reply). The hand
        keeps clamping to its active limits until STORE_PARAMS makes the working parameters active
        and permanent (``store=True``; it answers an ACK). Returns what was written and the active
        limits read back from the table.
        """
        for name, value in (("lower", lower_ticks), ("upper", upper_ticks)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"hand on {self.port}: {name} limit {value!r} is not an integer")
        if not (INT16_RANGE[0] <= lower_ticks < upper_ticks <= INT16_RANGE[1]):
            raise ValueError(f"hand on {self.port}: limits ({lower_ticks}, {upper_ticks}) must be "
                             f"lower < upper within int16")
        with self._lock:
            slot = limits_slot(self.read_param_table(), port=self.port)
            before = tuple(int(v) for v in slot.values)
            log.warning("hand on %s: writing parameter %d %r = [%d, %d]%s", self.port, slot.index,
                        slot.name, lower_ticks, upper_ticks, " and storing it" if store else "")
            self._send(CMD_GET_PARAM_LIST, struct.pack(">Hii", slot.index, lower_ticks, upper_ticks))
            if store:
                self._store_params()
            self.params = self.read_param_table()
            active = tuple(int(v) for v in limits_slot(self.params, port=self.port).values)
            if store:
                if active != (lower_ticks, upper_ticks):
                    raise HardwareError(f"hand on {self.port}: stored limits ({lower_ticks}, {upper_ticks}) "
                                        f"but the device reports {active}")
                self._limits = self._narrowed(active)
                self.limits_source = f"parameter {slot.index} {slot.name!r}"
        return {"parameter": slot.index, "name": slot.name, "written": [lower_ticks, upper_ticks],
                "stored": store, "before": list(before), "active_limits_ticks": list(active)}

    # -- internals --

    def _open(self) -> serial.SerialBase:
        cfg = self.config
        try:
            return serial.serial_for_url(cfg.port, baudrate=cfg.baud, timeout=cfg.timeout_s,
                                         write_timeout=max(cfg.timeout_s, 0.5), exclusive=cfg.exclusive)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(f"hand on {cfg.port}: cannot open the port ({exc}); is the USB-RS485 adapter "
                                f"plugged in, the path right, and your user in the dialout group?") from exc

    def _set_low_latency(self) -> str:
        """ASYNC_LOW_LATENCY (pyserial, Linux) and the FTDI latency timer at 1 ms; says what it got."""
        done, missing = [], []
        setter = getattr(self._serial, "set_low_latency_mode", None)
        if setter is None:
            missing.append(f"{type(self._serial).__name__} has no low-latency mode")
        else:
            try:
                setter(True)
                done.append("ASYNC_LOW_LATENCY set")
            except (NotImplementedError, ValueError, OSError) as exc:
                missing.append(f"ASYNC_LOW_LATENCY not set ({exc})")
        path = latency_timer_path(self.port)
        if path is not None:
            try:
                with open(path) as fh:
                    timer_ms = int(fh.read().strip() or 0)
                if timer_ms > 1:
                    with open(path, "w") as fh:
                        fh.write("1")
                    timer_ms = 1
                done.append(f"latency_timer {timer_ms} ms")
            except (OSError, ValueError) as exc:
                missing.append(f"{path} not set to 1 ms ({exc}); as root: echo 1 > {path}, or a udev rule")
        if missing:
            log.warning("hand on %s: %s; each request may wait for the USB adapter's latency timer "
                        "(16 ms by default on FTDI, a whole tick at 60 Hz)", self.port, "; ".join(missing))
        return "; ".join(done + missing)

    def _startup_limits(self) -> tuple[int, int]:
        fallback = self.config.limits_ticks
        try:
            self.params = self.read_param_table()
            slot, device = limits_from_table(self.params, port=self.port)
        except HardwareError as exc:
            if fallback is None:
                raise HardwareError(
                    f"{exc}; could not read the position limits from the parameter table (GET_PARAM_LIST "
                    f"index 0). Check the device id and that this is a SoftHand firmware, or set "
                    f"limits_ticks in the hand's config") from exc
            log.warning("hand on %s: could not read its parameter table (%s); using limits_ticks %s from "
                        "the config instead", self.port, exc, tuple(fallback))
            self.limits_source = "config limits_ticks (the parameter table could not be read)"
            return int(fallback[0]), int(fallback[1])
        self._check_modes()
        self.limits_source = f"parameter {slot.index} {slot.name!r}"
        return self._narrowed(device)

    def _narrowed(self, device: tuple[int, int]) -> tuple[int, int]:
        fallback = self.config.limits_ticks
        if fallback is None:
            return device
        narrowed = (max(device[0], int(fallback[0])), min(device[1], int(fallback[1])))
        if narrowed[0] >= narrowed[1]:
            raise HardwareError(f"hand on {self.port}: config limits_ticks {tuple(fallback)} do not overlap "
                                f"the device's limits {device}; fix limits_ticks in the hand's config")
        if narrowed != device:
            log.info("hand on %s: device limits %s narrowed to %s by the config", self.port, device, narrowed)
        return narrowed

    def _check_modes(self) -> None:
        """Refuse a device on which SET_INPUTS is not a position reference from this port."""
        control, inputs = find_param(self.params, CONTROL_MODE_PARAM_NAME), find_param(self.params,
                                                                                      INPUT_MODE_PARAM_NAME)
        if control is not None and control.choice not in POSITION_CONTROL_MODES:
            raise HardwareError(f"hand on {self.port}: control mode is {control.choice!r} (parameter "
                                f"{control.index}): SET_INPUTS would be a {control.choice} command, not a "
                                f"position; set it to Position with the vendor's tool")
        if inputs is not None and inputs.choice != USB_INPUT_MODE:
            raise HardwareError(f"hand on {self.port}: input mode is {inputs.choice!r} (parameter "
                                f"{inputs.index}): the hand ignores references from this port; set it to "
                                f"Usb with the vendor's tool")
        flag = find_param(self.params, LIMIT_FLAG_PARAM_NAME)
        if flag is not None and flag.values and not flag.values[0]:
            log.warning("hand on %s: the device's position limits are not active (parameter %d); this "
                        "adapter still clamps every reference to them", self.port, flag.index)
        device_id = find_param(self.params, DEVICE_ID_PARAM_NAME)
        if device_id is not None and device_id.values and device_id.values[0] != self.config.device_id:
            log.warning("hand on %s: the table's device id is %d, the config's %d", self.port,
                        device_id.values[0], self.config.device_id)

    def _read_startup_info(self) -> None:
        try:
            self.info_text = self.read_info()
        except HardwareError as exc:
            log.warning("hand on %s: GET_INFO failed (%s)", self.port, exc)
            return
        self.info = parse_info(self.info_text)
        if not self.info:
            log.warning("hand on %s: GET_INFO gave no readable text (%d bytes)", self.port,
                        len(self.info_text))

    def _read_exactly(self, n: int, deadline_s: float) -> bytes:
        data = bytearray()
        while len(data) < n and time.monotonic() < deadline_s:
            data += self._serial.read(n - len(data))
        return bytes(data)

    def _read_table(self) -> bytes:
        """The table after its request: the header, the first two bytes, then the rest to its size."""
        deadline_s = time.monotonic() + TABLE_TIMEOUT_S
        where = f"hand on {self.port}: reply to GET_PARAM_LIST(0)"
        head = self._read_exactly(6, deadline_s)
        if not head:
            raise HandTimeoutError(f"{where}: no answer (the device is silent)")
        if len(head) < 6 or head[:2] != HEADER:
            raise HandProtocolError(f"{where}: garbled start {head.hex(' ')} (expected 3a 3a ID N 0c P)")
        if head[2] != self.config.device_id or head[4] != CMD_GET_PARAM_LIST:
            raise HandProtocolError(f"{where}: answers id {head[2]} command {command_name(head[4])}")
        try:
            length, _ = table_length(head[5], head[3])
        except ValueError as exc:
            raise HandProtocolError(f"{where}: {exc}") from exc
        rest = self._read_exactly(length - 2, deadline_s)
        if len(rest) < length - 2:
            raise HandProtocolError(f"{where}: short table, {len(rest) + 2} of {length} bytes within "
                                    f"{TABLE_TIMEOUT_S:.1f} s")
        return head[4:] + rest

    def _read_until_quiet(self) -> bytes:
        """Raw bytes until ``INFO_GAP_S`` passes without one (GET_INFO's unframed text)."""
        old_timeout = self._serial.timeout
        data = bytearray()
        try:
            self._serial.timeout = INFO_FIRST_BYTE_S
            data += self._serial.read(1)
            self._serial.timeout = INFO_GAP_S
            while data and len(data) < INFO_MAX_BYTES:
                chunk = self._serial.read(INFO_MAX_BYTES - len(data))
                if not chunk:
                    break
                data += chunk
        except (serial.SerialException, OSError) as exc:
            raise HardwareError(f"hand on {self.port}: reading GET_INFO's text failed ({exc})") from exc
        finally:
            self._serial.timeout = old_timeout
        return bytes(data)

    def _store_params(self) -> None:
        """STORE_PARAMS: the working parameters become active and permanent; waits for its ACK."""
        self._write(CMD_STORE_PARAMS, b"")
        old_timeout = self._serial.timeout
        try:
            self._serial.timeout = STORE_TIMEOUT_S
            frame = read_frame(self._serial.read, port=self.port, command="STORE_PARAMS",
                               expected_id=self.config.device_id)
        finally:
            self._serial.timeout = old_timeout
        if frame.cmd != ACK_OK:
            raise HardwareError(f"hand on {self.port}: STORE_PARAMS answered {frame.cmd} (ACK_ERROR is 0): "
                                f"the device could not store its parameters")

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
        """A read with a framed reply; re-sent up to ``config.retries`` times. Returns the reply payload."""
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
