"""The SoftHand backend: wire format, the parameter table, and the real pyserial path against the
firmware-faithful emulator on a pty (``tests/softhand_emulator.py``)."""

from __future__ import annotations

import logging
import os
import struct
import time

import pytest
import serial
from softhand_emulator import (  # tests/ is on sys.path under pytest
    POS_LIMITS_INDEX,
    SoftHandEmulator,
    default_params,
    param_table,
)

from control_pc.cli import main as farm_main
from control_pc.hardware.base import HandTimeoutError, HardwareError
from control_pc.hardware.softhand import (
    CMD_ACTIVATE,
    CMD_GET_INFO,
    CMD_GET_MEASUREMENTS,
    CMD_GET_PARAM_LIST,
    CMD_PING,
    CMD_SET_INPUTS,
    HandProtocolError,
    SoftHand,
    SoftHandConfig,
    decode_frame,
    decode_int16s,
    encode_frame,
    limits_from_table,
    parse_info,
    parse_param_table,
    table_length,
)

TIMEOUT_S = 0.05
READ_COMMANDS = {CMD_PING, CMD_GET_PARAM_LIST, CMD_GET_INFO}


@pytest.fixture
def emulator():
    with SoftHandEmulator(limits_ticks=(0, 16000), position_ticks=1200, current_ma=-250) as emu:
        yield emu


@pytest.fixture
def hand(emulator):
    with SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S)) as hand:
        yield hand


def send_raw(emulator: SoftHandEmulator, frame: bytes) -> None:
    """Write bytes to the emulator as another program on the port would."""
    fd = os.open(emulator.port, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, frame)
    finally:
        os.close(fd)


# -- wire format -------------------------------------------------------------------------------


def test_encode_frame_matches_hand_computed_bytes():
    assert encode_frame(1, CMD_PING) == bytes([0x3A, 0x3A, 0x01, 0x02, 0x00, 0x00])
    assert encode_frame(1, CMD_ACTIVATE, b"\x03") == bytes([0x3A, 0x3A, 0x01, 0x03, 0x80, 0x03, 0x83])
    # SET_INPUTS 8000 (0x1F40), 0: N = 1 + 4 + 1 = 6, LRC = 0x82 ^ 0x1F ^ 0x40 ^ 0 ^ 0 = 0xDD
    assert encode_frame(2, CMD_SET_INPUTS, struct.pack(">hh", 8000, 0)) == bytes(
        [0x3A, 0x3A, 0x02, 0x06, 0x82, 0x1F, 0x40, 0x00, 0x00, 0xDD])
    # the table request, as qbAPI's commGetParamList(index 0) sends it
    assert encode_frame(1, CMD_GET_PARAM_LIST, b"\x00\x00") == bytes.fromhex("3a3a01040c00000c")


def test_decode_reply_whose_payload_bytes_are_colons():
    payload = b"\x3a\x3a" + b"\x00\x3a"  # positions 14906 and 58
    frame = encode_frame(0x3A, CMD_GET_MEASUREMENTS, payload)  # id 58 is ':' too
    reply = decode_frame(frame, expected_id=0x3A, expected_cmd=CMD_GET_MEASUREMENTS)
    assert reply.payload == payload
    assert decode_int16s(reply.payload) == [14906, 58]


def test_decode_rejects_bad_checksum_short_and_garbled_frames():
    good = encode_frame(1, CMD_GET_MEASUREMENTS, b"\x00\x10")
    with pytest.raises(HandProtocolError, match="bad checksum"):
        decode_frame(good[:-1] + bytes([good[-1] ^ 1]), port="/dev/ttyX")
    with pytest.raises(HandProtocolError, match="short reply"):
        decode_frame(good[:-2], port="/dev/ttyX")
    with pytest.raises(HandProtocolError, match="garbled header"):
        decode_frame(b"x" + good[1:], port="/dev/ttyX")
    with pytest.raises(HandProtocolError, match="device id 1, expected 2"):
        decode_frame(good, expected_id=2)
    with pytest.raises(HandTimeoutError, match="/dev/ttyX"):
        decode_frame(b"", port="/dev/ttyX", command="PING")


def test_table_length_follows_from_the_truncated_length_byte():
    # the SoftHand build: 36 parameters, 8 menus, 3050 bytes, length byte 3050 & 0xFF = 0xEA
    assert table_length(36, 0xEA) == (3050, 8)
    # the generic build's 12 menus with 70 parameters
    assert table_length(70, (50 * 70 + 150 * 12 + 50) & 0xFF) == (5350, 12)
    with pytest.raises(ValueError, match="fits no table"):
        table_length(36, 0xEB)  # odd: 50 * p + 150 * m + 50 is always even


def test_parse_table_reads_the_slots_as_the_vendor_tools_do():
    packet = param_table(default_params(1, (0, 16000), 3), 3)
    assert packet[0] == CMD_GET_PARAM_LIST and packet[1] == 36 and len(packet) == 3050
    # qbadmin reads parameter i's first item at 8 + 50 * (i - 1) of the buffer with the 4-byte header,
    # i.e. at 4 + 50 * (i - 1) of the packet: the limits (parameter 11) at 504
    assert struct.unpack(">ii", packet[504:512]) == (0, 16000)
    slots = parse_param_table(packet)
    slot, limits = limits_from_table(slots)
    assert (slot.index, slot.name, limits) == (11, "Pos. limits [inf, sup]:", (0, 16000))
    assert slots["Control mode:"].choice == "Position"
    assert slots["Input mode:"].choice == "Usb"
    assert slots["Device ID:"].values == (1,)
    with pytest.raises(HandProtocolError, match="bad checksum"):
        parse_param_table(packet[:-1] + bytes([packet[-1] ^ 1]))


def test_broken_limits_in_the_table_are_refused_with_the_fix():
    params = default_params(1, (0, 16000), 3)
    params[POS_LIMITS_INDEX - 1].values = [0x07000000 << 3, 0]  # what the old index-11 "read" stored
    with pytest.raises(HandProtocolError, match="--set-limits"):
        limits_from_table(parse_param_table(param_table(params, 3)))


def test_parse_info_lines():
    info = parse_info("\r\nFirmware version: SoftHand PRO firmware v. 2.0.1\r\n\r\n"
                      "ID: 1\r\nDevice: SOFTHAND PRO\r\n")
    assert info == {"Firmware version": "SoftHand PRO firmware v. 2.0.1", "ID": "1", "Device": "SOFTHAND PRO"}


def test_config_is_validated():
    with pytest.raises(ValueError, match="broadcast"):
        SoftHandConfig(port="/dev/ttyUSB0", device_id=0)
    with pytest.raises(ValueError, match="limits_ticks"):
        SoftHandConfig(port="/dev/ttyUSB0", limits_ticks=(100, 50))


# -- the emulator is the firmware --------------------------------------------------------------


def test_emulated_firmware_treats_a_nonzero_index_as_a_write_without_reply(emulator):
    # the old adapter's limits "read": GET_PARAM_LIST index 11, nothing after the index
    send_raw(emulator, encode_frame(1, CMD_PING))
    send_raw(emulator, encode_frame(1, CMD_GET_PARAM_LIST, b"\x00\x0b"))
    assert emulator.wait_until(lambda: emulator.param_writes)
    # parameter 11 is set from the LRC (0x07) and the rx buffer's leftovers, shifted by the resolution
    assert emulator.param_writes == [(11, "Pos. limits [inf, sup]:", [0x07000000 << 3, 0])]
    assert emulator.limits_ticks == (0, 16000)  # the working copy only, until STORE_PARAMS
    send_raw(emulator, encode_frame(1, 3))
    assert emulator.wait_until(lambda: emulator.stores == 1)
    assert emulator.limits_ticks == (0x07000000, 0)


def test_emulated_firmware_ignores_a_repeated_set_inputs(emulator):
    emulator.active = True
    for value in (0, 500, 500, 700):  # 0 equals the power-on memory
        send_raw(emulator, encode_frame(1, CMD_SET_INPUTS, struct.pack(">hh", value, 0)))
    assert emulator.wait_until(lambda: len(emulator.inputs) == 4)
    assert emulator.inputs == [(0, False), (500, True), (500, False), (700, True)]


# -- start-up ----------------------------------------------------------------------------------


def test_startup_on_default_settings_reads_and_never_writes(emulator):
    with SoftHand(SoftHandConfig(port=emulator.port)) as hand:
        assert hand.limits_ticks == (0, 16000)
        assert emulator.param_writes == []
        sent = bytes(emulator.raw_received)
    assert sent == (encode_frame(1, CMD_PING) + encode_frame(1, CMD_GET_PARAM_LIST, b"\x00\x00")
                    + encode_frame(1, CMD_GET_INFO, b"\x00\x00"))
    assert emulator.stores == 0


@pytest.mark.parametrize("retries", [0, 2])
def test_no_startup_path_writes_a_parameter(retries):
    """Every way start-up can go (answered, garbled, silent, unreadable table, refused modes) sends
    only reads: PING, GET_PARAM_LIST index 0 and GET_INFO."""
    scenarios = {
        "normal": lambda emu: None,
        "garbled reply": lambda emu: setattr(emu, "corrupt_checksum", True),
        "silent": lambda emu: setattr(emu, "silent", True),
        "broken limits": lambda emu: emu.set_param(POS_LIMITS_INDEX, [5 << 3, 1 << 3]),
        "pwm mode": lambda emu: emu.set_param(6, [1]),
    }
    for name, arrange in scenarios.items():
        with SoftHandEmulator(limits_ticks=(0, 16000)) as emu:
            arrange(emu)
            for limits in (None, (0, 15000)):
                try:
                    SoftHand(SoftHandConfig(port=emu.port, timeout_s=TIMEOUT_S, retries=retries,
                                            limits_ticks=limits)).close()
                except HardwareError:
                    pass
            time.sleep(0.05)
            assert emu.param_writes == [], name
            assert emu.stores == 0, name
            assert emu.received, name
            for cmd, payload in emu.received:
                assert cmd in READ_COMMANDS | {CMD_ACTIVATE}, (name, cmd)  # ACTIVATE 0 from close()
                if cmd == CMD_GET_PARAM_LIST:
                    assert payload == b"\x00\x00", (name, payload)


def test_startup_identifies_the_device_and_says_so(emulator, caplog):
    with caplog.at_level(logging.INFO), SoftHand(SoftHandConfig(port=emulator.port)) as hand:
        info = hand.describe()
    assert info["identity"] == "firmware 'SoftHand PRO firmware v. 2.0.1', device 'SOFTHAND PRO'"
    assert info["limits_ticks"] == [0, 16000]
    assert info["limits_source"] == "parameter 11 'Pos. limits [inf, sup]:'"
    assert (info["control_mode"], info["input_mode"], info["limit_active"]) == ("Position", "Usb", "YES")
    assert (info["position_ticks"], info["current_ma"]) == (1200, -250)
    assert "SoftHand PRO firmware v. 2.0.1" in caplog.text and emulator.port in caplog.text


def test_low_latency_on_a_pty_degrades_with_a_warning(emulator, caplog):
    with caplog.at_level(logging.WARNING), SoftHand(SoftHandConfig(port=emulator.port)) as hand:
        assert "ASYNC_LOW_LATENCY not set" in hand.low_latency
    assert "latency timer" in caplog.text and emulator.port in caplog.text


class LowLatencySerial(serial.Serial):
    """A pty port that takes ASYNC_LOW_LATENCY as a USB-serial driver does (a pty refuses the ioctl)."""

    def __init__(self, *args, **kwargs):
        self.low_latency_calls: list[bool] = []
        super().__init__(*args, **kwargs)

    def set_low_latency_mode(self, low_latency_settings):
        self.low_latency_calls.append(low_latency_settings)


def test_low_latency_is_set_where_the_port_takes_it(emulator, caplog):
    port = LowLatencySerial(emulator.port, baudrate=2_000_000, timeout=TIMEOUT_S)
    cfg = SoftHandConfig(port=emulator.port)
    with caplog.at_level(logging.WARNING), SoftHand(cfg, serial_port=port) as hand:
        assert hand.low_latency == "ASYNC_LOW_LATENCY set"
        assert port.low_latency_calls == [True]
    assert "latency" not in caplog.text
    with SoftHand(SoftHandConfig(port=emulator.port, low_latency=False)) as hand:
        assert hand.low_latency == "not requested"


def test_modes_that_make_set_inputs_no_position_are_refused(emulator):
    emulator.set_param(6, [1])  # Control mode: PWM
    with pytest.raises(HardwareError, match="control mode is 'PWM'"):
        SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S))
    emulator.set_param(6, [0])
    emulator.set_param(5, [2])  # Input mode: EMG proportional
    with pytest.raises(HardwareError, match="input mode is 'EMG proportional'"):
        SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S))


def test_broken_stored_limits_stop_startup_naming_the_port(emulator):
    emulator.set_param(POS_LIMITS_INDEX, [0x07000000 << 3, 0])
    with pytest.raises(HardwareError, match="--set-limits") as err:
        SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S))
    assert emulator.port in str(err.value)


def test_config_limits_narrow_the_device_limits(emulator):
    cfg = SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S, limits_ticks=(500, 30000))
    with SoftHand(cfg) as hand:
        assert hand.limits_ticks == (500, 16000)


def test_loop_url_falls_back_to_config_limits_and_says_so(caplog):
    # loop:// echoes each request: PING's echo is a valid reply, GET_PARAM_LIST's is no table
    cfg = SoftHandConfig(port="loop://", timeout_s=TIMEOUT_S, retries=0, limits_ticks=(0, 1000))
    with caplog.at_level(logging.WARNING), SoftHand(cfg) as hand:
        assert hand.limits_ticks == (0, 1000)
        assert hand.limits_source.startswith("config limits_ticks")
    assert "using limits_ticks" in caplog.text


def test_missing_port_names_it():
    with pytest.raises(HardwareError, match="/dev/ttyNOPE0"):
        SoftHand(SoftHandConfig(port="/dev/ttyNOPE0"))


def test_silent_device_at_start_up_raises_and_releases_the_port(emulator):
    emulator.silent = True
    cfg = SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S, retries=1)
    with pytest.raises(HandTimeoutError, match="PING"):
        SoftHand(cfg)
    emulator.silent = False
    SoftHand(cfg).close()  # the exclusive lock was released


# -- commands ----------------------------------------------------------------------------------


def test_commands_are_clamped_to_the_table_limits(emulator, hand):
    assert hand.set_position(25000) == 16000
    assert hand.set_position(-5) == 0
    assert emulator.wait_until(lambda: len(emulator.inputs) == 3)
    # the first reference after start-up is preceded by a neighbour (the firmware's memory is unknown)
    assert [value for value, _ in emulator.inputs] == [15999, 16000, 0]
    assert all(accepted for _, accepted in emulator.inputs)


def test_first_reference_after_power_on_is_not_lost_to_the_repeat_rule(emulator, hand):
    # the hand powered on half closed, motor active (Startup Activation), firmware memory 0
    emulator.position_ticks = 3000
    emulator.active = True
    hand.set_position(0)
    assert emulator.wait_until(lambda: emulator.reference_ticks == 0)
    assert emulator.inputs == [(1, True), (0, True)]


def test_activate_syncs_the_firmware_memory_so_a_changed_reference_counts(emulator, hand):
    hand.activate()
    assert emulator.wait_until(lambda: emulator.active)
    cmds = [cmd for cmd, _ in emulator.received]
    assert cmds[-2:] == [CMD_SET_INPUTS, CMD_ACTIVATE]  # the reference is set before the motor powers up
    assert emulator.inputs[-1][0] == 1200
    hand.set_position(9000)
    assert emulator.wait_until(lambda: emulator.inputs[-1] == (9000, True))
    deadline = time.monotonic() + 2.0
    seen = []
    while time.monotonic() < deadline:
        seen.append(hand.position_ticks())
        if seen[-1] == 9000:
            break
        time.sleep(0.01)
    assert seen[-1] == 9000
    assert any(1200 < p < 9000 for p in seen)  # moved through, not teleported
    assert hand.current_and_position() == (-250, 9000)


def test_a_repeated_reference_holds_where_the_hand_stalled(emulator, hand):
    emulator.obstacle_ticks = 5000  # an object in the way
    hand.activate()
    hand.set_position(9000)
    assert emulator.wait_until(lambda: emulator.position_ticks == 5000)
    assert emulator.wait_until(lambda: emulator.reference_ticks == 5000)  # the firmware's hold
    emulator.obstacle_ticks = None  # the object is taken away
    hand.set_position(9000)  # the same value again: ignored, the hand stays
    assert emulator.wait_until(lambda: emulator.inputs[-1] == (9000, False))
    time.sleep(0.1)
    assert emulator.position_ticks == 5000
    hand.set_position(9001)  # a changed value moves it
    assert emulator.wait_until(lambda: emulator.position_ticks == 9001)


def test_current_reading(emulator, hand):
    assert hand.current_ma() == -250
    emulator.current_ma = 800
    assert hand.current_ma() == 800


def test_close_deactivates(emulator):
    hand = SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S))
    hand.activate()
    hand.close()
    assert emulator.wait_until(lambda: emulator.activations[-1:] == [0])
    assert not emulator.active
    hand.close()  # twice is fine


def test_payload_and_limits_containing_colon_bytes():
    with SoftHandEmulator(device_id=0x3A, limits_ticks=(0x3A, 0x3A3A), position_ticks=0x3A3A) as emu:
        with SoftHand(SoftHandConfig(port=emu.port, device_id=0x3A, timeout_s=TIMEOUT_S, retries=0)) as hand:
            assert hand.limits_ticks == (58, 14906)
            assert hand.position_ticks() == 14906


def test_wrong_checksum_raises_protocol_error_naming_the_port(emulator):
    with SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S, retries=0)) as hand:
        emulator.corrupt_checksum = True
        with pytest.raises(HandProtocolError, match="bad checksum") as err:
            hand.position_ticks()
        assert emulator.port in str(err.value) and "GET_MEASUREMENTS" in str(err.value)
        emulator.truncate_next_reply = True
        with pytest.raises(HandProtocolError, match="short reply"):
            hand.position_ticks()
        assert hand.position_ticks() == 1200  # the port recovers: stale bytes are flushed


def test_one_garbled_reply_is_retried(emulator, hand):
    emulator.corrupt_checksum = True
    assert hand.position_ticks() == 1200


def test_silent_device_times_out_within_a_bounded_time(emulator, hand):
    emulator.silent = True
    start = time.monotonic()
    with pytest.raises(HandTimeoutError) as err:
        hand.position_ticks()
    elapsed_s = time.monotonic() - start
    assert elapsed_s < 1.0
    assert emulator.port in str(err.value) and "GET_MEASUREMENTS" in str(err.value)


# -- the explicit write --------------------------------------------------------------------------


def test_written_limits_take_effect_only_when_stored(emulator, hand):
    result = hand.write_position_limits(100, 15000)
    assert emulator.param_writes == [(11, "Pos. limits [inf, sup]:", [100 << 3, 15000 << 3])]
    assert (result["stored"], result["active_limits_ticks"]) == (False, [0, 16000])
    assert emulator.limits_ticks == (0, 16000) and hand.limits_ticks == (0, 16000)
    result = hand.write_position_limits(100, 15000, store=True)
    assert emulator.stores == 1 and emulator.limits_ticks == (100, 15000)
    assert result["active_limits_ticks"] == [100, 15000] and hand.limits_ticks == (100, 15000)
    assert hand.set_position(16000) == 15000


def test_write_limits_checks_its_arguments(hand, emulator):
    for bad in ((500, 100), (0, 40000), (0.5, 100), (True, 100)):
        with pytest.raises(ValueError, match="limit"):
            hand.write_position_limits(*bad)
    assert emulator.param_writes == []


def test_farm_hand_prints_and_writes_only_when_asked(emulator, capsys):
    assert farm_main(["hand", emulator.port]) == 0
    out = capsys.readouterr().out
    assert "limits_ticks: [0, 16000]" in out and "position_ticks: 1200" in out
    assert "SoftHand PRO firmware v. 2.0.1" in out
    assert emulator.param_writes == [] and emulator.activations == []  # the motor left as found
    assert farm_main(["hand", emulator.port, "--store"]) == 2  # --store alone is refused
    assert farm_main(["hand", emulator.port, "--set-limits", "0", "15500", "--store"]) == 0
    assert "stored: active now" in capsys.readouterr().out
    assert emulator.limits_ticks == (0, 15500) and emulator.stores == 1


def test_farm_hand_repairs_broken_stored_limits(emulator, capsys):
    emulator.set_param(POS_LIMITS_INDEX, [0x07000000 << 3, 0])  # as the old adapter plus a store left them
    assert farm_main(["hand", emulator.port]) == 2
    assert farm_main(["hand", emulator.port, "--set-limits", "0", "16000", "--store"]) == 0
    assert emulator.limits_ticks == (0, 16000)
    capsys.readouterr()


def test_describe_on_the_mock_hand():
    from control_pc.hardware.mock import MockHand
    from microtac_farm.sim.world.api import WorldAPI

    info = MockHand(WorldAPI()).describe()
    assert set(info) >= {"name", "limits_ticks", "position_ticks", "current_ma"}
    assert info["limits_ticks"][0] < info["limits_ticks"][1]
