"""The control loop refuses stale readings (with too few fresh the hand holds, the arm stops, the
event is logged) and resumes when they are fresh again; its threaded form paces itself on the cycle timer."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from control_pc.control.adapters import HoldStep, LeaderFollowerStep
from control_pc.control.lockstep import LockstepFingertips, LockstepRig, sensor_configs
from control_pc.control.loop import Command, ControlLoop, LoopConfig
from control_pc.controllers import LeaderFollower, load_gains
from control_pc.experiments.rig import Idle
from control_pc.farm.reading import Reading
from control_pc.hardware.mock import MockArm, MockHand
from microtac_farm import FINGERS
from microtac_farm.common.errors import StaleReadingError
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.params import load_world_params
from microtac_farm.sim.world.world import World


class Ramp:
    """Closes the hand one tick per tick and asks the arm to move (so holding and stopping show)."""

    target = 0.0

    def step(self, inputs):
        self.target += 50.0
        return Command(hand_position_ticks=self.target,
                       arm_velocity=np.array([0.02, 0, 0, 0, 0, 0]), record={"controller": "ramp"})


def test_a_loop_waiting_for_its_first_readings_holds_without_a_warning(caplog):
    api = WorldAPI(World(load_world_params()))
    tips = LockstepFingertips(api, oracle=True, render=False, latency_ticks=2)
    rig = LockstepRig(api, tips, Ramp(), LoopConfig(max_reading_age_s=0.05))
    with caplog.at_level("DEBUG", logger="control_pc.control.loop"):
        records = rig.run(0.2)
    assert records[0].stale and not records[-1].stale  # held until the first readings came
    start = [r for r in caplog.records if "readings refused" in r.getMessage()]
    assert len(start) == 1 and start[0].levelname == "DEBUG"  # starting, not losing its sensors
    assert len(rig.loop.stale_events) == 1  # ... and still recorded
    tips.kill("ring")
    tips.kill("little")
    caplog.clear()
    with caplog.at_level("DEBUG", logger="control_pc.control.loop"):
        rig.run(0.2)
    lost = [r for r in caplog.records if "readings refused" in r.getMessage()]
    assert len(lost) == 1 and lost[0].levelname == "WARNING"  # once they came, losing them warns


def test_too_few_fresh_readings_hold_the_hand_stop_the_arm_and_are_logged(caplog):
    api = WorldAPI(World(load_world_params()))
    tips = LockstepFingertips(api, oracle=True, render=False)
    rig = LockstepRig(api, tips, Ramp(), LoopConfig(max_reading_age_s=0.05))
    rig.run(0.5)
    assert api.world.hand_command_ticks > 1000 and api.world.arm.velocity[0] > 0
    tips.kill("ring")  # its node died mid-grasp: control goes on with four
    tips.kill("little")  # and a second one: three of five are too few
    with caplog.at_level("WARNING"):
        records = rig.run(0.5)
    held = api.world.hand_command_ticks
    stale = [r for r in records if r.stale]
    assert len(stale) >= 25  # refused from the fourth tick on (50 ms limit at 60 Hz)
    assert all(r.sent_hand_ticks is None and r.command is None for r in stale)
    assert "ring" in stale[-1].stale and "little" in stale[-1].stale
    assert api.world.arm.velocity[0] == pytest.approx(0.0, abs=1e-9)  # stopped
    assert api.world.hand_command_ticks == held  # no command reached the hand
    assert len(rig.loop.stale_events) == 1 and "ring" in rig.loop.stale_events[0][1]
    assert any("holding the hand" in m for m in caplog.messages)
    tips.revive("ring")
    tips.revive("little")
    rig.run(0.2)
    assert api.world.hand_command_ticks > held  # control resumed


def test_leader_follower_step_turns_a_push_into_base_frame_velocity():
    api = WorldAPI(World(load_world_params(overrides={"obj": "bar"})))
    tips = LockstepFingertips(api, oracle=True, render=False)
    api.command_hand(7400)
    api.advance(1.0)
    api.remove_support()
    api.advance(0.5)
    rig = LockstepRig(api, tips, LeaderFollowerStep(LeaderFollower(load_gains().leader_follower)))
    rig.run(0.2)  # baseline captured, nothing moves
    assert np.linalg.norm(api.world.arm.velocity) < 1e-6
    w = api.world
    push = 3.0 * w.grasp_axes()[1]  # 3 N along y' (down, with the hand upright)
    w._step_leader = lambda h: setattr(w, "leader_force_n", push)  # noqa: SLF001 - a steady push
    records = rig.run(0.5)
    v = np.asarray(records[-1].command.record["v_base_m_s"])
    assert v[2] < -0.01  # the arm follows the push down (y' is the base frame's -z when upright)
    assert abs(v[0]) < 0.2 * abs(v[2]) and abs(v[1]) < 0.2 * abs(v[2])


class FakeFarm:
    def __init__(self):
        self.now = time.monotonic

    def latest(self, finger, max_age_s=None):
        t = self.now()
        return Reading(finger, 1, t, t, 0.0, 1.0, {"fx_n": 0.0, "fy_n": 0.0, "fz_n": 0.0})


def test_threaded_loop_runs_on_the_cycle_timer():
    api = WorldAPI(World(load_world_params()))
    seen = threading.Event()
    loop = ControlLoop(FakeFarm(), MockHand(api), MockArm(api), HoldStep(1000), LoopConfig(rate_hz=100),
                       on_tick=lambda r: seen.set())
    loop.start()
    assert seen.wait(2.0)
    deadline = time.monotonic() + 5.0
    while loop.timer.ticks < 20 and time.monotonic() < deadline:
        time.sleep(0.01)
    loop.stop()
    stats = loop.timer.stats()
    assert stats["ticks"] >= 20 and "jitter_p99_ms" in stats
    assert api.world.hand_command_ticks == 1000


def test_no_command_of_a_replaced_controller_reaches_the_hand_after_set_controller():
    """A trial swaps the controller and then replaces the world: the old controller's last command
    must not land on the new world's hand (it would close it on the fresh cup)."""
    api = WorldAPI(World(load_world_params()))
    sent: list[tuple[str, float]] = []
    in_step, release = threading.Event(), threading.Event()

    class RecordingHand(MockHand):
        def set_position(self, ticks):
            time.sleep(0.02)  # a round trip to the hand (a loaded machine, a serial write)
            sent.append(("hand", float(ticks)))
            return super().set_position(ticks)

    class Slow:
        def step(self, inputs):
            in_step.set()
            release.wait(2.0)  # the tick is mid-way when the procedure swaps the controller
            return Command(hand_position_ticks=9000.0, record={"controller": "slow"})

    loop = ControlLoop(FakeFarm(), RecordingHand(api), MockArm(api), Slow(), LoopConfig(rate_hz=100))
    loop.start()
    try:
        assert in_step.wait(2.0)
        def swap():
            loop.set_controller(Idle())
            sent.append(("swapped", 0.0))

        swapper = threading.Thread(target=swap)
        swapper.start()
        time.sleep(0.05)
        release.set()
        swapper.join(2.0)
        time.sleep(0.05)
    finally:
        loop.stop()
    assert ("swapped", 0.0) in sent
    after = sent[sent.index(("swapped", 0.0)) + 1:]
    assert ("hand", 9000.0) in sent and ("hand", 9000.0) not in after


def test_lockstep_fingertips_refuse_old_readings():
    api = WorldAPI(World(load_world_params()))
    tips = LockstepFingertips(api, oracle=True, render=False)
    with pytest.raises(StaleReadingError, match="no reading"):
        tips.latest("index")
    tips.capture(1.0)
    assert set(FINGERS) == {f for f in FINGERS if tips.latest(f, 0.1)}
    tips.now_s = 1.2
    with pytest.raises(StaleReadingError, match="200 ms old"):
        tips.latest("index", 0.1)


def test_lockstep_latency_delivers_each_reading_ticks_after_its_frame():
    api = WorldAPI(World(load_world_params()))
    seen = []

    class Watch:
        def step(self, inputs):
            seen.append((inputs.time_s, {f: r.capture_time_s for f, r in inputs.readings.items()}))
            return Command(hand_position_ticks=7000.0, record={"controller": "watch"})

    tips = LockstepFingertips(api, oracle=True, render=False, latency_ticks=2)
    rig = LockstepRig(api, tips, Watch())
    records = rig.run(0.2)
    assert records[0].stale and records[1].stale  # nothing has arrived yet on the first two ticks
    dt = rig.dt_s
    for now, captured in seen:
        assert set(captured) == set(FINGERS)
        assert all(now - t == pytest.approx(2 * dt) for t in captured.values())
    # a node that dies loses the frames it had not sent: once revived, the loop sees the last
    # reading it had delivered (until that is too old) and then frames taken after the revival,
    # never the two that were in flight when it died
    tips.kill("ring")
    killed_at = api.world.time_s
    rig.run(0.05)  # dead for three ticks: its last frames would still be young enough to act on
    tips.revive("ring")
    revived_at = api.world.time_s
    seen.clear()
    rig.run(0.1)
    ring = [captured["ring"] for _, captured in seen if "ring" in captured]
    in_flight = [c for c in ring if killed_at - 2 * dt + 1e-9 < c <= killed_at + 1e-9]
    assert ring and not in_flight and max(ring) > revived_at
    with pytest.raises(ValueError, match="latency_ticks"):
        LockstepFingertips(api, oracle=True, render=False, latency_ticks=-1)


def test_lockstep_oracle_noise_is_white_noise_of_the_given_sd_on_the_true_forces():
    api = WorldAPI(World(load_world_params()))
    api.world.command_hand(7300.0)  # a grip on the cup: nonzero forces to add the noise to
    api.world.advance(1.0)
    exact = LockstepFingertips(api, oracle=True, render=False)
    noisy = LockstepFingertips(api, oracle=True, render=False, oracle_noise_n=0.002)
    errors = []
    for _ in range(400):  # no time passes between captures: both read the same true contact
        exact.capture(api.world.time_s)
        noisy.capture(api.world.time_s)
        truth, reading = exact.latest("index").predictions, noisy.latest("index").predictions
        errors.append([reading[k] - truth[k] for k in ("fx_n", "fy_n", "fz_n")])
        assert reading["z_mm"] == truth["z_mm"]  # only the forces are noisy
    errors = np.array(errors)
    assert truth["fz_n"] > 0.05
    assert np.all(np.abs(errors.mean(axis=0)) < 0.0004)  # unbiased
    assert np.allclose(errors.std(axis=0), 0.002, rtol=0.15)  # of the sd asked for
    assert abs(np.corrcoef(errors[1:, 1], errors[:-1, 1])[0, 1]) < 0.15  # white: frame to frame
    with pytest.raises(ValueError, match="needs oracle"):
        LockstepFingertips(api, oracle=False, configs={}, render=False, oracle_noise_n=0.001)
    with pytest.raises(ValueError, match="oracle_noise_n"):
        LockstepFingertips(api, oracle=True, render=False, oracle_noise_n=-0.001)


def test_lockstep_shear_scale_scales_the_reported_shear_only():
    api = WorldAPI(World(load_world_params()))
    api.world.command_hand(7500.0)
    api.world.advance(1.0)
    api.world.remove_support()  # the cup's weight loads the fingertips' shear
    api.world.advance(1.0)
    exact = LockstepFingertips(api, oracle=True, render=False)
    scaled = LockstepFingertips(api, oracle=True, render=False, shear_scale=0.7)
    exact.capture(api.world.time_s)
    scaled.capture(api.world.time_s)
    truth, reading = exact.latest("thumb").predictions, scaled.latest("thumb").predictions
    assert abs(truth["fy_n"]) > 0.005
    assert reading["fx_n"] == pytest.approx(0.7 * truth["fx_n"])
    assert reading["fy_n"] == pytest.approx(0.7 * truth["fy_n"])
    assert reading["fz_n"] == truth["fz_n"] and reading["z_mm"] == truth["z_mm"]
    for bad in (0.0, -0.5, 2.5, float("nan")):
        with pytest.raises(ValueError, match="shear_scale"):
            LockstepFingertips(api, oracle=True, render=False, shear_scale=bad)


@pytest.mark.slow
def test_lockstep_fingertips_read_a_frame_as_the_node_does():
    """One pipeline: the reading a lock-step fingertip makes of its frame is the one a sensor node
    (VirtualSensor) makes of the same frame, bit for bit."""
    from microtac_farm.node.sensor import VirtualSensor
    from microtac_farm.node.sources import Frame

    api = WorldAPI(World(load_world_params()))
    api.command_hand(7400)
    api.advance(1.0)
    config = sensor_configs()["index"]
    tips = LockstepFingertips(api, configs={"index": config})
    tip = tips.tips["index"]
    frames, render = [], tip.twin.render_contact

    def recording_render(contact, add_noise):
        frames.append(render(contact, add_noise))
        return frames[-1]

    tip.twin.render_contact = recording_render
    tips.capture(api.world.time_s)
    reading = tips.latest("index")
    assert reading.predictions is not None and reading.predictions["fz_n"] > 0.05  # in contact

    node = VirtualSensor(config, source=tip.sensor.source)
    node._ssim = tip.ssim  # the twin's reference, as the lock-step fingertip took it
    ref, _processed = node._make_reading(Frame(frames[0], 1, 0.0, "index"))
    assert ref["predictions"] == reading.predictions and ref["ssim"] == reading.ssim
    # without a model the reading carries SSIM only
    no_model = LockstepFingertips(api, configs={})
    no_model.capture(api.world.time_s)
    assert no_model.latest("index").predictions is None and no_model.latest("index").ssim < 1.0
    with pytest.raises(ValueError, match="render=False"):
        LockstepFingertips(api, configs={"index": config}, render=False)


def test_the_loops_jitter_statistics_cover_a_whole_run_not_its_last_seconds():
    # a run's summary takes the loop's period and jitter from its timer: a late tick early in a
    # 30-trial run (24,000 ticks) must still be in them
    now = [0.0]
    api = WorldAPI(World(load_world_params()))
    loop = ControlLoop(FakeFarm(), MockHand(api), MockArm(api), HoldStep(1000), LoopConfig(rate_hz=60))
    late = [0.0]  # how late the next tick wakes
    loop.timer._clock = lambda: now[0]  # noqa: SLF001 - a simulated clock, no sleeping
    loop.timer._sleep = lambda s: now.__setitem__(0, now[0] + s + late[0])  # noqa: SLF001
    for i in range(24000):
        late[0] = 0.005 if i < 600 and i % 2 else 0.0  # every other one of the first 600
        loop.timer.wait()
    stats = loop.timer.stats()
    assert stats["jitter_p99_ms"] > 4.0
