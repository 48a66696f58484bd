"""The SoftHand backend: wire format, and the real pyserial path against an emulator on a pty."""

from __future__ import annotations

import logging
import struct
import time

import pytest
from softhand_emulator import SoftHandEmulator  # tests/ is on sys.path under pytest

from control_pc.hardware.base import HandTimeoutError, HardwareError
from control_pc.hardware.softhand import (
    CMD_ACTIVATE,
    CMD_GET_MEASUREMENTS,
    CMD_PING,
    CMD_SET_INPUTS,
    HandProtocolError,
    SoftHand,
    SoftHandConfig,
    decode_frame,
    decode_int16s,
    encode_frame,
    parse_limits_reply,
)

TIMEOUT_S = 0.05


@pytest.fixture
def emulator():
    with SoftHandEmulator(limits_ticks=(0, 16000), position_ticks=1200, current_ma=-250) as emu:
        yield emu


@pytest.fixture
def hand(emulator):
    with SoftHand(SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S)) as hand:
        yield hand


# -- wire format -------------------------------------------------------------------------------


def test_encode_frame_matches_hand_computed_bytes():
    assert encode_frame(1, CMD_PING) == bytes([0x3A, 0x3A, 0x01, 0x02, 0x00, 0x00])
    assert encode_frame(1, CMD_ACTIVATE, b"\x03") == bytes([0x3A, 0x3A, 0x01, 0x03, 0x80, 0x03, 0x83])
    # SET_INPUTS 8000 (0x1F40), 0: N = 1 + 4 + 1 = 6, LRC = 0x82 ^ 0x1F ^ 0x40 ^ 0 ^ 0 = 0xDD
    assert encode_frame(2, CMD_SET_INPUTS, struct.pack(">hh", 8000, 0)) == bytes(
        [0x3A, 0x3A, 0x02, 0x06, 0x82, 0x1F, 0x40, 0x00, 0x00, 0xDD])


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


def test_limits_layout():
    assert parse_limits_reply(struct.pack(">ii", 0, 16000)) == (0, 16000)
    with pytest.raises(HandProtocolError, match="8 bytes"):
        parse_limits_reply(b"\x00\x0b")


def test_config_is_validated():
    with pytest.raises(ValueError, match="broadcast"):
        SoftHandConfig(port="/dev/ttyUSB0", device_id=0)
    with pytest.raises(ValueError, match="limits_ticks"):
        SoftHandConfig(port="/dev/ttyUSB0", limits_ticks=(100, 50))


# -- the hand on a pty -------------------------------------------------------------------------


def test_limits_are_read_from_the_device_and_commands_clamped_to_them(emulator, hand):
    assert hand.limits_ticks == (0, 16000)
    assert hand.set_position(25000) == 16000
    assert hand.set_position(-5) == 0
    assert emulator.wait_until(lambda: len(emulator.inputs_received) == 2)
    assert [first for first, _ in emulator.inputs_received] == [16000, 0]


def test_payload_and_limits_containing_colon_bytes():
    with SoftHandEmulator(device_id=0x3A, limits_ticks=(0x3A, 0x3A3A), position_ticks=0x3A3A) as emu:
        with SoftHand(SoftHandConfig(port=emu.port, device_id=0x3A, timeout_s=TIMEOUT_S, retries=0)) as hand:
            assert hand.limits_ticks == (58, 14906)
            assert hand.position_ticks() == 14906


def test_activate_set_read_round_trip_with_the_motor_moving(emulator, hand):
    hand.activate()
    assert emulator.wait_until(lambda: emulator.active)
    cmds = [cmd for cmd, _ in emulator.received]
    assert cmds[-2:] == [CMD_SET_INPUTS, CMD_ACTIVATE]  # the reference is set before the motor powers up
    assert emulator.inputs_received[-1][0] == 1200
    assert hand.position_ticks() == 1200
    hand.set_position(9000)
    deadline = time.monotonic() + 2.0
    seen = []
    while time.monotonic() < deadline:
        seen.append(hand.position_ticks())
        if seen[-1] == 9000:
            break
        time.sleep(0.01)
    assert seen[-1] == 9000
    assert any(1200 < p < 9000 for p in seen)  # moved through, not teleported
    current_ma, position_ticks = hand.current_and_position()
    assert (current_ma, position_ticks) == (-250, 9000)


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


def test_silent_device_at_start_up_raises_and_releases_the_port(emulator):
    emulator.silent = True
    cfg = SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S, retries=1)
    with pytest.raises(HandTimeoutError, match="PING"):
        SoftHand(cfg)
    emulator.silent = False
    SoftHand(cfg).close()  # the exclusive lock was released


def test_config_limits_narrow_the_device_limits(emulator):
    cfg = SoftHandConfig(port=emulator.port, timeout_s=TIMEOUT_S, limits_ticks=(500, 30000))
    with SoftHand(cfg) as hand:
        assert hand.limits_ticks == (500, 16000)


def test_loop_url_falls_back_to_config_limits_and_says_so(caplog):
    # loop:// echoes each request: PING's echo is a valid reply, GET_PARAM_LIST's is not a limits reply
    cfg = SoftHandConfig(port="loop://", timeout_s=TIMEOUT_S, retries=0, limits_ticks=(0, 1000))
    with caplog.at_level(logging.WARNING), SoftHand(cfg) as hand:
        assert hand.limits_ticks == (0, 1000)
    assert "using limits_ticks" in caplog.text


def test_missing_port_names_it():
    with pytest.raises(HardwareError, match="/dev/ttyNOPE0"):
        SoftHand(SoftHandConfig(port="/dev/ttyNOPE0"))
