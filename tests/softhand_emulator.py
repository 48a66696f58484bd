"""A SoftHand emulator on the far end of a pseudo-terminal, built from the SoftHand firmware's source.

Source: NMMI/SoftHandPRO-and-Generic-FW-PSoC5 (firmware v. 2.0.1, ``SOFTHAND_FW`` build), files under
``src/``. Each behaviour and where it comes from:

- Receiving (``interruptions.c``, ``interrupt_manager``): a byte state machine. ``'::'`` (the last two
  bytes seen) starts a frame, then the id, then N; N <= 1 or N > 128 drops the frame; a frame for
  another id is skipped (UNLOAD); a frame for this id or broadcast 0 is copied with
  ``memcpy(g_rx.buffer, data, N)`` into a 128-byte buffer that is never cleared, so bytes past N are
  what earlier, longer frames left there. The three bytes ``'?' CR LF`` outside a frame answer the
  info text.
- Checking (``command_processing.c``, ``commProcess``): a frame whose LRC (XOR of the first N-1 bytes,
  ``LCRChecksum``) differs from its last byte is ignored; unknown commands are ignored; nothing is
  answered for either.
- Replies (``commWrite``): ``'::' id N`` then the packet; N is written as ``(uint8)packet_length``.
- ``CMD_PING`` (``cmd_ping``): ``[0, 0]``.
- ``CMD_ACTIVATE`` (``cmd_activate``): no reply; in position control the reference becomes the present
  position; bit 0 switches the motor.
- ``CMD_SET_INPUTS`` (``cmd_set_inputs``): no reply. A static ``last_aux_int16`` (0 at power-on) holds
  the previous command; a command equal to it leaves ``change_ext_ref_flag`` unset and is ignored
  (only the first motor is compared when the second motor is off). ``last_aux_int16`` is updated
  either way. An accepted value is shifted left by the encoder resolution and clamped to the
  *active* (``c_mem``) position limits when the limit flag is set.
- Hold (``interruptions.c``, ``motor_control_SH``, SoftHand PRO's not-reversible motor): when the
  motor has stood still for 250 control cycles, the reference becomes the present position and the
  motor is switched off; ``change_ext_ref_flag`` is cleared after every control cycle, so only a
  changed command moves the motor again. The emulator counts standing still in time
  (``hold_after_s``).
- ``CMD_GET_MEASUREMENTS``, ``CMD_GET_CURRENTS``, ``CMD_GET_CURR_AND_MEAS`` (``cmd_get_measurements``,
  ``cmd_get_currents``, ``cmd_get_curr_and_meas``): big-endian int16, positions shifted right by the
  resolution; the second current is an estimate.
- ``CMD_GET_INFO`` (``infoGet``, ``prepare_generic_info``, ``putString``): raw text, no header, no
  length, no checksum.
- ``CMD_GET_PARAM_LIST`` (``manage_param_list``, ``get_param_list``): index 0 answers the table read
  from the active parameters (``c_mem``): ``packet_length = 50 * params + 150 * menus + 50`` bytes,
  ``[12, params]``, then a 50-byte slot per parameter at ``2 + 50 * i`` (type, item count, the values
  big-endian, ``"<i+1> - <name>"`` plus the menu choice, then for a flag its menu number and the
  struct number), then the menus at ``2 + 50 * params + 150 * j``, the LRC last. Its length byte is
  ``packet_length & 0xFF``. **Any other index i writes parameter i-1** of the working parameters
  (``g_mem``) from ``g_rx.buffer[3:]`` and answers nothing; position limits (custom ``POS_LIM`` in
  ``set_custom_param``) are two big-endian int32 shifted left by the resolution.
- ``CMD_STORE_PARAMS`` (``cmd_store_params``, ``memStore``): the working parameters become the active
  ones (and are stored); answers ``ACK_OK`` as ``[1, 1]``.
- Defaults (``memInit``, ``memInit_SoftHandPro``): id 1, resolution 3, position control, USB input,
  limit flag on, limits [0, 16000] (``limits_ticks``).

Test switches that no firmware has: ``silent`` (answer nothing), ``corrupt_checksum`` (the next reply
has a wrong LRC), ``truncate_next_reply`` (the next reply loses its last 2 bytes), ``obstacle_ticks``
(the motor cannot close past it). Records: ``raw_received`` (every byte the client sent),
``received`` (cmd, payload of each valid frame for this device), ``inputs`` ((value, accepted) per
SET_INPUTS), ``param_writes`` ((index, name, values) per nonzero GET_PARAM_LIST index), ``stores``.

Example::

    from tests.softhand_emulator import SoftHandEmulator
    from control_pc.hardware.softhand import SoftHand, SoftHandConfig
    with SoftHandEmulator(limits_ticks=(0, 16000)) as emu:
        with SoftHand(SoftHandConfig(port=emu.port)) as hand:
            hand.set_position(25000)     # 16000
        emu.param_writes                 # [] : nothing was written
"""

from __future__ import annotations

import os
import select
import struct
import threading
import time
import tty
from dataclasses import dataclass

# commands.h
CMD_PING, CMD_STORE_PARAMS, CMD_GET_INFO, CMD_GET_PARAM_LIST = 0, 3, 6, 12
CMD_ACTIVATE, CMD_SET_INPUTS = 128, 130
CMD_GET_MEASUREMENTS, CMD_GET_CURRENTS, CMD_GET_CURR_AND_MEAS = 132, 133, 134
INFO_ALL = 0
ACK_OK = 1
PARAM_BYTE_SLOT, PARAM_MENU_SLOT = 50, 150
RX_BUFFER_BYTES = 128
TYPE_FLAG, TYPE_INT8, TYPE_UINT8, TYPE_INT16, TYPE_UINT16, TYPE_INT32, TYPE_UINT32, TYPE_FLOAT = range(8)
TYPE_STRING = 9
STRUCT_FORMATS = {TYPE_FLAG: "B", TYPE_INT8: "b", TYPE_UINT8: "B", TYPE_INT16: "h", TYPE_UINT16: "H",
                  TYPE_INT32: "i", TYPE_UINT32: "I", TYPE_FLOAT: "f", TYPE_STRING: "B"}
# menus of the SOFTHAND_FW build (manage_param_list's MENU_LIST): number, choices
MENUS = [
    (1, [" Usb", " Handle", " EMG proportional", " EMG Integral", " EMG FCFS", " EMG FCFS Advanced",
         " Joystick", " EMG proportional NC"]),
    (2, [" Position", " PWM", " Current", " Position and Current"]),
    (3, [" NO", " YES"]),
    (4, [" Right", " Left"]),
    (5, [" OFF", " ON"]),
    (6, [" None", " Only SD/RTC", " Only BT", " SD/RTC + BT"]),
    (7, [" None", " Low (100 us delay for each 8-bit register read)",
         " High (300 us delay for each 8-bit register read)"]),
    (8, [" GENERIC USER", " Maria", " R01"]),
]
MENUS_THAT_RESET = {4, 5, 6, 8}
# globals.h STRUCTURES INDEX
ST_DEVICE, ST_MOTOR, ST_ENCODER, ST_EMG, ST_IMU, ST_EXPANSION, ST_USER, ST_SH_SPEC = (
    0, 10, 20, 30, 40, 50, 60, 70)


@dataclass
class Param:
    name: str
    type: int
    values: list
    menu: int = 0
    struct: int = ST_DEVICE


def default_params(device_id: int, limits_ticks: tuple[int, int], resolution: int) -> list[Param]:
    """The 36 parameters of the SOFTHAND_FW build, in the firmware's order (PARAM_LIST)."""
    lo, hi = limits_ticks
    return [
        Param("Device ID:", TYPE_UINT8, [device_id]),
        Param("Position PID [P, I, D]:", TYPE_FLOAT, [0.04, 0.0, 0.06], struct=ST_MOTOR),
        Param("Current PID [P, I, D]:", TYPE_FLOAT, [0.5, 0.002, 0.0], struct=ST_MOTOR),
        Param("Startup Activation:", TYPE_FLAG, [1], menu=3, struct=ST_MOTOR),
        Param("Input mode:", TYPE_FLAG, [0], menu=1, struct=ST_MOTOR),
        Param("Control mode:", TYPE_FLAG, [0], menu=2, struct=ST_MOTOR),
        Param("Resolutions:", TYPE_UINT8, [resolution] * 3, struct=ST_ENCODER),
        Param("Measurement Offsets:", TYPE_INT16, [0, 0, 0], struct=ST_ENCODER),
        Param("Multipliers:", TYPE_FLOAT, [1.0, 1.0, 1.0], struct=ST_ENCODER),
        Param("Pos. limit active:", TYPE_FLAG, [1], menu=3, struct=ST_MOTOR),
        # held as the firmware holds them: encoder counts, shifted left by the resolution
        Param("Pos. limits [inf, sup]:", TYPE_INT32, [lo << resolution, hi << resolution], struct=ST_MOTOR),
        Param("Max steps [neg, pos]:", TYPE_INT32, [0, 0], struct=ST_MOTOR),
        Param("Current limit:", TYPE_INT16, [2500], struct=ST_MOTOR),
        Param("EMG thresholds:", TYPE_UINT16, [100, 100], struct=ST_EMG),
        Param("EMG calibration on startup:", TYPE_FLAG, [0], menu=3, struct=ST_EMG),
        Param("EMG max values:", TYPE_UINT32, [1024, 1024], struct=ST_EMG),
        Param("EMG max speeds:", TYPE_UINT8, [100, 100], struct=ST_EMG),
        Param("Absolute encoder position:", TYPE_FLAG, [0], menu=3, struct=ST_ENCODER),
        Param("Motor handle ratio:", TYPE_INT8, [22], struct=ST_ENCODER),
        Param("PWM rescaling:", TYPE_FLAG, [0], menu=3, struct=ST_MOTOR),
        Param("Current lookup:", TYPE_FLOAT, [0.0] * 6, struct=ST_MOTOR),
        Param("Date of maintenance [D/M/Y]:", TYPE_UINT8, [1, 1, 24]),
        Param("Rest position:", TYPE_INT32, [7000 << resolution], struct=ST_SH_SPEC),
        Param("Rest position time delay (ms):", TYPE_INT32, [10], struct=ST_SH_SPEC),
        Param("Rest vel closure (ticks/sec):", TYPE_INT32, [10000], struct=ST_SH_SPEC),
        Param("Rest position enabled:", TYPE_FLAG, [0], menu=3, struct=ST_SH_SPEC),
        Param("EMG inversion:", TYPE_FLAG, [0], menu=3, struct=ST_EMG),
        Param("Hand side:", TYPE_FLAG, [0], menu=4),
        Param("Enable IMUs:", TYPE_FLAG, [0], menu=5, struct=ST_IMU),
        Param("Read Expansion port:", TYPE_FLAG, [0], menu=6, struct=ST_EXPANSION),
        Param("Reset counters:", TYPE_FLAG, [0], menu=3),
        Param("Last checked Time [D/M/Y H:M:S]:", TYPE_UINT8, [1, 1, 24, 0, 0, 0], struct=ST_EXPANSION),
        Param("SPI read delay (IMU):", TYPE_FLAG, [0], menu=7, struct=ST_IMU),
        Param("On board IMU conf. [a, g, m, q, t]:", TYPE_UINT8, [1, 1, 0, 0, 0], struct=ST_IMU),
        Param("User ID:", TYPE_FLAG, [0], menu=8),
        Param("User code:", TYPE_STRING, list(b"GENERI"), struct=ST_USER),
    ]


POS_LIMITS_INDEX = 11  # 1-based, as GET_PARAM_LIST counts
RESOLUTIONS_INDEX = 7
LIMIT_FLAG_INDEX = 10


def lrc(data: bytes) -> int:
    value = 0
    for byte in data:
        value ^= byte
    return value


def param_table(params: list[Param], resolution: int) -> bytes:
    """``get_param_list``'s packet (without the ``'::' id N`` header) for these parameter values."""
    n_params, n_menus = len(params), len(MENUS)
    length = PARAM_BYTE_SLOT * n_params + PARAM_MENU_SLOT * n_menus + PARAM_BYTE_SLOT
    packet = bytearray(length)
    packet[0], packet[1] = CMD_GET_PARAM_LIST, n_params
    for idx, param in enumerate(params):
        base = 2 + PARAM_BYTE_SLOT * idx
        values = param.values
        if idx + 1 in (POS_LIMITS_INDEX, 23):  # custom POS_LIM and REST_POS: shifted right by the resolution
            values = [v >> resolution for v in values]
        fmt = STRUCT_FORMATS[param.type]
        body = struct.pack(f">{len(values)}{fmt}", *values)
        packet[base], packet[base + 1] = param.type, len(values)
        packet[base + 2: base + 2 + len(body)] = body
        text = f"{idx + 1} - {param.name}"
        if param.menu:
            text += dict(MENUS)[param.menu][values[0]]
        encoded = text.encode("ascii")
        string_length = len(encoded) + (1 if param.menu else 0)  # the firmware counts the NUL for a menu
        at = base + 2 + len(body)
        packet[at: at + len(encoded)] = encoded
        if param.type == TYPE_FLAG:
            packet[at + string_length] = [number for number, _ in MENUS].index(param.menu) + 1
            packet[at + string_length + 2] = param.struct
        else:
            packet[at + string_length + 1] = param.struct
        assert at + string_length + 3 <= base + PARAM_BYTE_SLOT, param.name
    for j, (number, choices) in enumerate(MENUS):
        text = "".join(f"{u} ->{choice}\n" for u, choice in enumerate(choices))
        if number in MENUS_THAT_RESET:
            text += "The board will reset\n"
        at = 2 + PARAM_BYTE_SLOT * n_params + PARAM_MENU_SLOT * j
        packet[at: at + len(text)] = text.encode("ascii")
    packet[-1] = lrc(packet[:-1])
    return bytes(packet)


class SoftHandEmulator:
    """Use as ``with SoftHandEmulator() as emu:``; the client opens ``emu.port`` (the pty slave path)."""

    def __init__(self, device_id: int = 1, limits_ticks: tuple[int, int] = (0, 16000),
                 position_ticks: int = 0, speed_ticks_per_s: float = 40000.0, current_ma: int = 0,
                 resolution: int = 3, hold_after_s: float = 0.05) -> None:
        self.device_id = device_id
        self.resolution = resolution
        self.speed_ticks_per_s = speed_ticks_per_s
        self.current_ma = current_ma
        self.hold_after_s = hold_after_s
        self.active_params = default_params(device_id, limits_ticks, resolution)  # c_mem
        self.working_params = default_params(device_id, limits_ticks, resolution)  # g_mem
        # test switches
        self.silent = False
        self.corrupt_checksum = False
        self.truncate_next_reply = False
        self.obstacle_ticks: int | None = None
        # records
        self.raw_received = bytearray()
        self.received: list[tuple[int, bytes]] = []
        self.inputs: list[tuple[int, bool]] = []
        self.param_writes: list[tuple[int, str, list]] = []
        self.stores = 0
        self.activations: list[int] = []
        self.bad_frames = 0
        self.active = False

        self._lock = threading.Lock()
        self._position = float(position_ticks)
        self._reference = float(position_ticks)
        self._last_input = 0  # cmd_set_inputs' static last_aux_int16, 0 at power-on
        self._still_since: float | None = None
        self._last_s = time.monotonic()
        self._rx = bytearray(RX_BUFFER_BYTES)  # g_rx.buffer, never cleared
        self._state = "WAIT_START"
        self._queue = [0, 0, 0]
        self._for_me = False
        self._frame = bytearray()
        self._frame_length = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.master_fd)
        tty.setraw(self.slave_fd)
        self.port = os.ttyname(self.slave_fd)

    # -- state the tests read and set --

    @property
    def limits_ticks(self) -> tuple[int, int]:
        """The active (c_mem) limits, in ticks."""
        lo, hi = self.active_params[POS_LIMITS_INDEX - 1].values
        return lo >> self.resolution, hi >> self.resolution

    @property
    def working_limits_raw(self) -> tuple[int, int]:
        """The working (g_mem) limits as the firmware holds them (encoder counts)."""
        lo, hi = self.working_params[POS_LIMITS_INDEX - 1].values
        return lo, hi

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
            self._advance()
            return int(round(self._reference))

    def set_param(self, index: int, values: list, *, active: bool = True, working: bool = True) -> None:
        """Set parameter ``index`` (1-based) directly, as a stored configuration would."""
        for params, wanted in ((self.active_params, active), (self.working_params, working)):
            if wanted:
                params[index - 1].values = list(values)

    def wait_until(self, predicate, timeout_s: float = 2.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.005)
        return predicate()

    def info_text(self) -> str:
        """``prepare_generic_info``'s text (the leading part)."""
        reference = int(round(self._reference))
        return ("\r\nFirmware version: SoftHand PRO firmware v. 2.0.1\r\n\r\n"
                "DEVICE INFO\r\n"
                f"ID: {self.device_id}\r\n"
                "Device: SOFTHAND PRO\r\n"
                "Hand side: RIGHT\r\n"
                "User: GENERIC USER\r\n\r\n"
                "MOTOR 1 INFO\r\n"
                f"Motor reference - Position: {reference} \r\n"
                f"Motor enabled: {'YES' if self.active else 'NO'}\r\n"
                "PWM rescaling activation: NO\n"
                "PWM Limit: 100\r\n\r\n"
                "MEASUREMENTS INFO\r\n"
                f"Sensor value: {int(round(self._position))}, 0, 0\r\n")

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

    # -- the motor --

    def _clamp_raw(self, value_ticks: int) -> float:
        raw = value_ticks << self.resolution
        lo, hi = self.active_params[POS_LIMITS_INDEX - 1].values
        if self.active_params[LIMIT_FLAG_INDEX - 1].values[0]:
            raw = min(max(raw, lo), hi)
        return float(raw >> self.resolution)

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._last_s = now - self._last_s, now
        if not self.active:
            self._still_since = None
            return
        step = self.speed_ticks_per_s * dt
        target = self._reference
        if self.obstacle_ticks is not None:
            target = min(target, float(self.obstacle_ticks))
        before = self._position
        self._position += max(-step, min(step, target - self._position))
        if abs(self._position - before) > 1e-9:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = now
        elif now - self._still_since >= self.hold_after_s:
            self._reference = self._position  # the hold: the reference becomes the present position

    # -- receiving, as interrupt_manager does --

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master_fd], [], [], 0.005)
            with self._lock:
                self._advance()
            if not ready:
                continue
            try:
                data = os.read(self.master_fd, 4096)
            except OSError:
                return
            self.raw_received += data
            for byte in data:
                self._receive(byte)

    def _receive(self, byte: int) -> None:
        if self._state == "WAIT_START":
            self._queue = [self._queue[1], self._queue[2], byte]
            if self._queue[1] == 0x3A and self._queue[2] == 0x3A:
                self._queue = [0, 0, 0]
                self._state = "WAIT_ID"
            elif self._queue == [ord("?"), 13, 10]:
                self._queue = [0, 0, 0]
                self._send_raw(self.info_text().encode("ascii"))
        elif self._state == "WAIT_ID":
            self._for_me = byte in (self.device_id, 0)
            self._state = "WAIT_LENGTH"
        elif self._state == "WAIT_LENGTH":
            if byte <= 1 or byte > RX_BUFFER_BYTES:
                self._state = "WAIT_START"
            else:
                self._frame_length = byte
                self._frame = bytearray()
                self._state = "RECEIVE" if self._for_me else "UNLOAD"
        elif self._state == "RECEIVE":
            self._frame.append(byte)
            if len(self._frame) >= self._frame_length:
                self._rx[: self._frame_length] = self._frame
                self._state = "WAIT_START"
                self._process(self._frame_length)
        elif self._state == "UNLOAD":
            self._frame_length -= 1
            if not self._frame_length:
                self._state = "WAIT_START"

    # -- commProcess --

    def _process(self, length: int) -> None:
        rx = self._rx
        if lrc(rx[: length - 1]) != rx[length - 1]:
            self.bad_frames += 1
            return
        cmd = rx[0]
        self.received.append((cmd, bytes(rx[1: length - 1])))
        with self._lock:
            self._advance()
            if cmd == CMD_PING:
                self._reply(bytes([CMD_PING, CMD_PING]))
            elif cmd == CMD_ACTIVATE:
                self.activations.append(rx[1])
                self._reference = self._position
                self.active = bool(rx[1] & 0x01)
                self._still_since = None
            elif cmd == CMD_SET_INPUTS:
                value = struct.unpack(">h", bytes(rx[1:3]))[0]
                accepted = value != self._last_input
                self._last_input = value
                self.inputs.append((value, accepted))
                if accepted:
                    self._reference = self._clamp_raw(value)
                    self._still_since = None
            elif cmd == CMD_GET_MEASUREMENTS:
                self._reply(self._packet(CMD_GET_MEASUREMENTS, [self._position_word(), 0, 0]))
            elif cmd == CMD_GET_CURRENTS:
                self._reply(self._packet(CMD_GET_CURRENTS, [self.current_ma, 0]))
            elif cmd == CMD_GET_CURR_AND_MEAS:
                self._reply(self._packet(CMD_GET_CURR_AND_MEAS,
                                         [self.current_ma, 0, self._position_word(), 0, 0]))
            elif cmd == CMD_GET_INFO:
                if struct.unpack(">H", bytes(rx[1:3]))[0] == INFO_ALL:
                    self._send_raw(self.info_text().encode("ascii"))
            elif cmd == CMD_GET_PARAM_LIST:
                self._param_list(struct.unpack(">H", bytes(rx[1:3]))[0])
            elif cmd == CMD_STORE_PARAMS:
                for active, working in zip(self.active_params, self.working_params):
                    active.values = list(working.values)
                self.stores += 1
                self._reply(bytes([ACK_OK, ACK_OK]))

    def _position_word(self) -> int:
        return int(round(self._position))

    @staticmethod
    def _packet(cmd: int, values: list[int]) -> bytes:
        body = bytes([cmd]) + struct.pack(f">{len(values)}h", *values)
        return body + bytes([lrc(body)])

    def _param_list(self, index: int) -> None:
        if index == 0:
            self._reply(param_table(self.active_params, self.resolution))
            return
        if index > len(self.working_params):
            self.param_writes.append((index, "?", []))
            return
        param = self.working_params[index - 1]
        fmt = STRUCT_FORMATS[param.type]
        size = struct.calcsize(fmt)
        count = len(param.values)
        data = bytes(self._rx[3: 3 + size * count])
        values = list(struct.unpack(f">{count}{fmt}", data))
        if index in (POS_LIMITS_INDEX, 23):  # custom setters: shifted left by the resolution
            values = [int(v) << self.resolution for v in values]
        param.values = values
        self.param_writes.append((index, param.name, values))

    def _reply(self, packet: bytes) -> None:
        frame = bytearray(b"::" + bytes([self.device_id, len(packet) & 0xFF]) + packet)
        if self.corrupt_checksum:
            self.corrupt_checksum = False
            frame[-1] ^= 0xFF
        if self.truncate_next_reply:
            self.truncate_next_reply = False
            frame = frame[:-2]
        self._send_raw(bytes(frame))

    def _send_raw(self, data: bytes) -> None:
        if self.silent:
            return
        view = memoryview(data)
        while view:
            _, writable, _ = select.select([], [self.master_fd], [], 1.0)
            if not writable:
                return
            written = os.write(self.master_fd, view)
            view = view[written:]
