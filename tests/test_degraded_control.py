"""Control on the fingers that remain: the grasp frame from four fingertips scaled to five, a
change of fingers that no rate, derivative or velocity sees, and the loop that holds only when
fewer than ``min_fresh_fingers`` are fresh."""

from __future__ import annotations

import numpy as np
import pytest

from control_pc.control.adapters import ForceFeedbackStep
from control_pc.control.lockstep import LockstepFingertips, LockstepRig
from control_pc.control.loop import Command, LoopConfig, TickInputs
from control_pc.controllers import (
    ForceFeedback,
    GraspFrame,
    GraspFrameTracker,
    LeaderFollower,
    ShearRate,
    load_gains,
)
from control_pc.farm.reading import Reading
from microtac_farm import FINGERS
from microtac_farm.sim.world.api import WorldAPI
from microtac_farm.sim.world.params import load_world_params
from microtac_farm.sim.world.world import World

# a load growing at 0.5 N/s in Fy, shared unevenly: each finger carries its weight of it
WEIGHTS = {"thumb": 0.3, "index": 0.2, "middle": 0.2, "ring": 0.25, "little": 0.05}
FY0_N = {"thumb": 1.0, "index": 1.0, "middle": 1.0, "ring": 2.0, "little": 1.0}  # ring presses harder
RATE_N_PER_S = 0.5


def forces_at(t: float, fingers=FINGERS) -> dict:
    return {f: (0.1 * WEIGHTS[f], FY0_N[f] + RATE_N_PER_S * t * WEIGHTS[f], 2.0 * WEIGHTS[f] + 0.5)
            for f in fingers}


def test_grasp_frame_scales_the_fingers_given_to_the_total():
    four = {f: (0.0, 1.0, 2.0) for f in FINGERS[:4]}
    frame = GraspFrame.from_fingers(four, total=5)
    assert (frame.fy_n, frame.fz_n, frame.scale) == (pytest.approx(5.0), pytest.approx(10.0), 1.25)
    assert frame.fingers == tuple(FINGERS[:4])
    assert GraspFrame.from_fingers(four).scale == 1.0  # no total: the plain sum
    with pytest.raises(ValueError, match="fewer than the 4 fingers"):
        GraspFrame.from_fingers(four, total=3)


def test_tracker_rebase_is_the_step_of_the_change_of_fingers_alone():
    tracker = GraspFrameTracker(5)
    assert tracker.form(forces_at(0.0)).rebase_n is None
    assert tracker.form(forces_at(0.1)).rebase_n is None  # the same fingers: no step
    four = [f for f in FINGERS if f != "ring"]
    dropped = tracker.form(forces_at(0.2, four))
    # measured on the previous tick (t = 0.1): 5/4 of the four's sum less the five's sum
    prev = forces_at(0.1)
    for axis in range(3):
        five = sum(v[axis] for v in prev.values())
        scaled_four = 1.25 * sum(prev[f][axis] for f in four)
        assert dropped.rebase_n[axis] == pytest.approx(scaled_four - five)
    assert tracker.form(forces_at(0.3, four)).rebase_n is None
    back = tracker.form(forces_at(0.4))
    now = forces_at(0.4)
    fy_five = sum(v[1] for v in now.values())
    assert back.rebase_n[1] == pytest.approx(fy_five - 1.25 * sum(now[f][1] for f in four))


@pytest.mark.parametrize("method", ["difference", "least_squares"])
def test_shear_rate_through_a_finger_dropping_out_and_back_reads_no_step(method):
    """Without the rebase the ring finger's drop-out (it presses 1 N harder than the others) is a
    step of about 1 N in the scaled sum: 1.2 N/s on a 50-sample window at 60 Hz, against a true
    rate of 0.5 N/s. With it the rate stays on the scaled load's own rate throughout."""
    tracker, rate, naive = GraspFrameTracker(5), ShearRate(50, method), ShearRate(50, method)
    seen, seen_naive = [], []
    for k in range(300):
        t = k / 60
        fingers = [f for f in FINGERS if f != "ring"] if 100 <= k < 200 else FINGERS
        frame = tracker.form(forces_at(t, fingers))
        if frame.rebase_n is not None:
            rate.shift(frame.rebase_n[0], frame.rebase_n[1])
        r = rate.push(t, frame.fx_n, frame.fy_n)
        rn = naive.push(t, frame.fx_n, frame.fy_n)
        if r is not None:
            seen.append(r[1])
            seen_naive.append(rn[1])
    # five fingers read 0.5 N/s; four of them, scaled, read 1.25 x their share of it
    four_rate = 1.25 * RATE_N_PER_S * (1 - WEIGHTS["ring"])
    assert min(seen) >= min(RATE_N_PER_S, four_rate) - 1e-9
    assert max(seen) <= max(RATE_N_PER_S, four_rate) + 1e-9
    assert max(abs(a - b) for a, b in zip(seen_naive, seen)) > 1.0  # the step the rebase removes


def test_force_feedback_command_does_not_jump_when_a_finger_drops_out():
    gains = load_gains().force_feedback
    ff = ForceFeedback(gains)
    tracker = GraspFrameTracker(5)
    commands = []
    for k in range(240):
        t = k / 60
        fingers = [f for f in FINGERS if f != "ring"] if k >= 150 else FINGERS
        out = ff.step(t, tracker.form(forces_at(t, fingers)), 8000.0)
        commands.append(out.position_ticks)
    steps = np.abs(np.diff(commands[60:]))
    assert steps.max() < 2 * np.median(steps) + 1.0  # the drop at k=150 is one tick like the others
    assert commands[-1] > commands[150]  # and control goes on: the load still grows, the grip too


def test_leader_follower_moves_its_baseline_with_the_change_of_fingers():
    lf = LeaderFollower(load_gains().leader_follower)
    tracker = GraspFrameTracker(5)
    still = {f: (0.2 * WEIGHTS[f], 1.0 * WEIGHTS[f] + 0.1, 3.0 * WEIGHTS[f] + 0.4) for f in FINGERS}
    assert lf.step(tracker.form(still)).velocity_m_s == (0.0, 0.0, 0.0)
    four = {f: v for f, v in still.items() if f != "thumb"}  # the heaviest finger goes
    out = lf.step(tracker.form(four))
    assert out.velocity_m_s == (0.0, 0.0, 0.0) and max(abs(v) for v in out.force_n) < 1e-9


class _Fixed:
    """A reading source whose fingers can be made stale one by one."""

    def __init__(self):
        self.stale: set = set()
        self.now = 0.0

    def latest(self, finger, max_age_s=None):
        from microtac_farm.common.errors import StaleReadingError

        if finger in self.stale:
            raise StaleReadingError(f"sensor '{finger}': newest reading is 300 ms old")
        return Reading(finger, int(self.now * 60), self.now, self.now, self.now,
                       0.9, {"fx_n": 0.0, "fy_n": 1.0, "fz_n": 2.0})


class _Recorder:
    def __init__(self):
        self.inputs: list[TickInputs] = []

    def step(self, inputs):
        self.inputs.append(inputs)
        return Command(hand_position_ticks=7000.0, record={"controller": "rec"})


def test_loop_runs_on_four_fresh_fingers_and_holds_on_three(caplog):
    from control_pc.hardware.mock import MockHand

    api = WorldAPI(World(load_world_params()))
    source, ctrl = _Fixed(), _Recorder()
    from control_pc.control.loop import ControlLoop

    loop = ControlLoop(source, MockHand(api), None, ctrl, LoopConfig())
    source.stale = {"little"}  # from the start: no reading yet is no drop-out
    assert set(loop.tick(0.8).missing) == {"little"} and loop.finger_events == []
    source.stale = set()
    loop.tick(0.9)
    source.stale = {"ring"}
    with caplog.at_level("WARNING"):
        rec = loop.tick(1.0)
    assert rec.stale == "" and rec.command is not None and set(rec.missing) == {"ring"}
    assert "ring" not in ctrl.inputs[-1].readings and len(ctrl.inputs[-1].readings) == 4
    assert any("finger 'ring' left out" in m for m in caplog.messages)
    source.stale = {"ring", "little"}
    rec = loop.tick(1.1)
    assert rec.command is None and "3 of 5 fingertips fresh" in rec.stale and "little" in rec.stale
    source.stale = set()
    rec = loop.tick(1.2)
    assert rec.missing == {} and rec.command is not None
    assert [(e[1], e[2]) for e in loop.finger_events] == [("ring", "out"), ("little", "out"),
                                                          ("ring", "back"), ("little", "back")]
    strict = ControlLoop(source, MockHand(api), None, _Recorder(), LoopConfig(min_fresh_fingers=5))
    source.stale = {"ring"}
    assert strict.tick(2.0).command is None
    with pytest.raises(ValueError, match="min_fresh_fingers must be in 1..5"):
        LoopConfig(min_fresh_fingers=6)


def test_lockstep_force_feedback_goes_on_through_a_dead_fingertip_and_logs_it(tmp_path):
    """The ring fingertip dies 0.5 s into a hold under force feedback: the loop keeps commanding
    the hand on the other four (scaled) and the tick log names the fingers each tick used."""
    from control_pc.experiments.recording import TickLog, read_ticks

    api = WorldAPI(World(load_world_params()))
    api.command_hand(7400)
    api.advance(1.0)
    api.remove_support()
    api.advance(0.5)
    tips = LockstepFingertips(api, oracle=True, render=False, latency_ticks=1)
    log = TickLog(tmp_path / "ticks.csv")
    rig = LockstepRig(api, tips, ForceFeedbackStep(ForceFeedback(load_gains().force_feedback)),
                      LoopConfig(), on_tick=log)
    rig.run(1.5)
    tips.kill("ring")
    records = rig.run(1.0)
    log.close()
    assert not any(r.stale for r in records)
    late = records[10:]
    assert all(r.command is not None and set(r.missing) == {"ring"} for r in late)
    ticks = read_ticks(tmp_path / "ticks.csv")
    used = ticks.text("fingers_used")
    assert used[5] == "+".join(FINGERS) and used[-1] == "thumb+index+middle+little"
    assert "ring:" in ticks.text("missing")[-1]
    assert sum(1 for r in records if r.command.record.get("rebased")) == 1
    assert records[-1].command.record["grasp_scale"] == 1.25


@pytest.mark.slow
@pytest.mark.parametrize("exp", ["exp1", "exp2"])
def test_a_fingertip_dead_mid_ramp_or_mid_pour_drops_and_crushes_nothing(exp):
    """The paper's trial on the lock-step rig (shipped models): the ring fingertip dies 2 s into
    exp1's 200 g ramp or exp2's pour and is back 3 s later (about a cold restart here). The loop
    runs on the other four meanwhile; the trial completes, nothing is dropped or crushed."""
    from control_pc.experiments.faults import lockstep_trial

    r = lockstep_trial(exp, 0, "ring", after_s=2.0, down_s=3.0)
    assert r["killed_at_s"] is not None and r["revived_at_s"] is not None
    assert not r["dropped"] and not r["crushed"] and r["passed"], r
    assert r["degraded_ticks"] >= 150  # 3 s at 60 Hz, less the readings still young at the death
    assert r["held_ticks"] <= 1  # the start-up tick before any reading, no more
    assert r["fingers_used_while_dead"] == ["thumb+index+middle+little"]


def test_the_summary_names_a_dead_node_as_the_cause_never_the_load():
    from control_pc.experiments.summary import summarise_run, timing_warning, to_markdown

    loop = {"ticks": 600, "overruns": 0, "period_target_ms": 1000 / 60, "period_p50_ms": 16.7,
            "period_p99_ms": 30.0, "jitter_p50_ms": 0.5, "jitter_p99_ms": 10.0}
    readings = {"ticks": 600, "held_ticks": 40, "degraded_ticks": 120, "time_scale": 1.0,
                "age_p50_ms": 17.0, "age_p90_ms": 30.0, "age_p99_ms": 60.0}
    death = "node 'ring' died at t=12.3 s (killed by signal 9), restarted after 0.6 s (restart 1)"
    assert "load" in timing_warning(loop, readings)  # no death known: the held ticks are the load's
    text = timing_warning(loop, readings, [death])
    assert text.startswith(death) and "load" not in text
    assert "fewer fingertips than five in 120 of 600 ticks" in text and "stale readings in 40" in text
    late = timing_warning(loop, dict(readings, age_p50_ms=40.0), [death])
    assert late.startswith(death) and "load" not in late and "40 ms old at p50" in late
    summary = summarise_run("exp3", None, [], 1.0, loop, readings, services=[death],
                            abandoned=[{"trial": "lead-2", "abandoned": death}], ended=None)
    md = to_markdown(summary)
    assert summary["passed"] is False and "Services that died: " + death in md
    assert "Trial lead-2 abandoned" in md and "in 120 of 600 ticks" in md
