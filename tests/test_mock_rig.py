"""The mock hand and arm on a real-time world: one state call serves a control tick's queries."""

from __future__ import annotations

import time

import numpy as np
import pytest

from control_pc.control.loop import Command, ControlLoop, LoopConfig
from control_pc.farm.reading import Reading
from control_pc.hardware.mock import MockArm, MockHand, WorldState, mock_rig
from microtac_farm import FINGERS
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.params import load_world_params
from microtac_farm.sim.world.world import World


class CountingWorld:
    """A ``WorldAPI`` that writes down every call made to it, by name."""

    def __init__(self, api: WorldAPI):
        self.api, self.calls = api, []

    def __getattr__(self, name):
        method = getattr(self.api, name)

        def call(*args, **kwargs):
            self.calls.append(name)
            return method(*args, **kwargs)

        return call


class Farm:
    def latest(self, finger, max_age_s=None):
        t = time.monotonic()
        return Reading(finger, 1, t, t, 0.0, 1.0, {"fx_n": 0.0, "fy_n": 0.0, "fz_n": 0.0})


class HoldAndRest:
    def step(self, inputs):
        return Command(hand_position_ticks=inputs.hand_position_ticks + 500.0, arm_velocity=np.zeros(6))


def _tick_calls(world: CountingWorld, hand, arm, ticks: int = 4) -> tuple[list, list]:
    loop = ControlLoop(Farm(), hand, arm, HoldAndRest(), LoopConfig(fingers=FINGERS))
    per_tick, inputs = [], []
    for _ in range(ticks):
        world.calls.clear()
        record = loop.tick()
        world.api.advance(1 / 60)  # the world moves on between ticks, as in real time
        per_tick.append(list(world.calls))
        inputs.append((record.inputs.hand_position_ticks, record.inputs.arm_pose.tolist()))
    return per_tick, inputs


def test_a_tick_makes_three_world_calls_with_the_shared_state_and_sees_the_same_inputs():
    shared = CountingWorld(WorldAPI(World(load_world_params())))
    apart = CountingWorld(WorldAPI(World(load_world_params())))
    for w in (shared, apart):
        w.api.activate_hand(True)
    calls, seen = _tick_calls(shared, *mock_rig(shared, state_max_age_s=0.5))
    calls_apart, seen_apart = _tick_calls(apart, MockHand(apart), MockArm(apart))
    assert all(c == ["rig_state", "command_hand", "command_arm_velocity"] for c in calls)
    assert all(c == ["arm_state", "hand_state", "command_hand", "arm_state", "command_arm_velocity"]
               for c in calls_apart)
    assert seen == seen_apart  # every tick read the state the world had at its start
    assert seen[-1][0] > seen[0][0]  # and the hand moved between them


def test_a_command_makes_the_next_query_of_that_part_read_the_world_again():
    world = CountingWorld(WorldAPI(World(load_world_params())))
    clock = [0.0]
    state = WorldState(world, max_age_s=1.0, clock=lambda: clock[0])
    hand, arm = MockHand(world, state), MockArm(world, state=state)
    hand.position_ticks(), arm.tcp_pose(), hand.current_ma()
    assert world.calls == ["hand_limits", "rig_state"]
    hand.set_position(4000)
    arm.fault()  # the arm was not commanded: still the state read before
    assert world.calls[-1] == "command_hand"
    hand.position_ticks()
    assert world.calls[-1] == "rig_state"
    clock[0] = 2.0  # older than max_age_s: read again
    arm.tcp_pose()
    assert world.calls.count("rig_state") == 3


def test_moving_is_answered_from_the_state_a_tick_just_read():
    world = CountingWorld(WorldAPI(World(load_world_params())))
    clock = [0.0]
    state = WorldState(world, max_age_s=0.005, clock=lambda: clock[0])
    arm = MockArm(world, state=state)
    arm.tcp_pose()
    assert arm.moving() is False and world.calls == ["rig_state"]  # the same state, no call
    clock[0] = 0.01
    arm.moving()
    assert world.calls == ["rig_state", "rig_state"]


def test_a_negative_state_age_is_refused():
    with pytest.raises(ValueError, match="state_max_age_s"):
        WorldState(WorldAPI(), max_age_s=-1.0)
