"""The twin's live renderer: scripted contact states, the simulated source, the world seam."""

from __future__ import annotations

from dataclasses import astuple

import numpy as np
import pytest

from microtac_farm.common.errors import ConfigError
from microtac_farm.node.config import ProcessingConfig, ScriptContactConfig, SimulatedSourceConfig
from microtac_farm.node.processing import SSIMReference, process_frame
from microtac_farm.node.sources.simulated import SimulatedSource
from microtac_farm.sim.twin.contact import ContactParams, ContactPose, solve_contact
from microtac_farm.sim.twin.live import (
    SCRIPTS,
    ContactStateProvider,
    ScriptedContact,
    make_renderer,
    renderer_for,
)

SMALL = ProcessingConfig(size=(240, 135))


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_scripts_are_periodic_and_start_and_end_out_of_contact(script):
    s = ScriptedContact(script=script, period_s=2.0)
    assert isinstance(s, ContactStateProvider)
    for t in np.linspace(0, 2, 23):
        a, later, other = (astuple(s.contact_pose(f, when)) for f, when in
                           (("index", t), ("index", t + 2.0), ("ring", t)))
        assert a == other and np.allclose(a, later, atol=1e-9)
    assert s.contact_pose("index", 0.0).z_mm == 0.0
    assert s.contact_pose("index", 1.99).z_mm == 0.0


def test_tap_shear_presses_then_shears_round_a_circle():
    s = ScriptedContact("tap_shear", period_s=4.0, depth_mm=2.0, shear_mm=1.0)
    poses = [s.contact_pose("index", t) for t in np.linspace(0, 4, 401)]
    z = np.array([p.z_mm for p in poses])
    xy = np.array([(p.x_mm, p.y_mm) for p in poses])
    assert z.max() == pytest.approx(2.0) and (z == 0).sum() > 50  # no-contact intervals
    assert np.all(np.linalg.norm(xy, axis=1)[z < 1e-9] < 1e-9)  # never shears out of contact
    angles = np.arctan2(xy[:, 1], xy[:, 0])[np.linalg.norm(xy, axis=1) > 0.99]
    assert np.ptp(np.unwrap(angles)) == pytest.approx(2 * np.pi, abs=0.1)  # once round
    shifted = astuple(ScriptedContact(phase_s=1.0).contact_pose("index", 0.5))
    assert np.allclose(shifted, astuple(ScriptedContact().contact_pose("index", 1.5)))


def test_renderer_is_deterministic_in_time_and_built_from_a_simulated_source_config():
    cfg = SimulatedSourceConfig(script=ScriptContactConfig(script="tap_shear"))
    r = renderer_for("index", cfg)
    r.time_origin_s = 0.0
    frame = r.render(1.6)
    assert frame.shape == (720, 1280) and frame.dtype == np.uint8
    assert r.last_contact.in_contact and r.last_contact.fz_n > 0
    again = make_renderer("index", time_origin_s=0.0)
    assert np.array_equal(again.render(1.6), frame)
    with pytest.raises(ConfigError, match="script"):
        make_renderer("index", script="wiggle")


def test_simulated_source_frames_follow_the_script_and_ssim_falls_during_a_press():
    renderer = make_renderer("index", script="tap", period_s=1.0, depth_mm=3.0)
    ref = SSIMReference(process_frame(renderer.reference_frame(), SMALL))
    frames = []
    with SimulatedSource("index", renderer, rate_hz=60) as src:
        last = -1
        while len(frames) < 75:  # 1.25 s: one period and a bit
            f = src.next_frame(last, timeout_s=2)
            frames.append(f)
            last = f.index
    script = renderer.provider
    free, pressed = [], []
    for f in frames:
        t = f.capture_time_s - renderer.time_origin_s
        u = script.phase(t)
        score = ref.score(process_frame(f.image, SMALL))
        if u < 0.15 or u > 0.85:  # well inside the no-contact intervals (0-0.2, 0.8-1)
            free.append(score)
        elif 0.45 < u < 0.55:  # well inside the hold at full depth
            pressed.append(score)
    assert free and pressed
    assert min(free) > 0.97
    assert max(pressed) < min(free) - 0.05
    assert len({f.image.tobytes() for f in frames}) > 10  # frames change with the script


def test_a_provider_given_to_the_renderer_renders_the_contacts_it_solves():
    solved = solve_contact(ContactPose(z_mm=2.0, x_mm=0.5), ContactParams())

    class World:
        closed = False

        def contact(self, finger, time_s):
            return solved

        def close(self):
            self.closed = True

    r = make_renderer("thumb", provider=World(), noise=False)
    frame = r.render(0.0)
    assert r.last_contact is solved
    assert np.array_equal(frame, r.sensor.render_contact(solved, add_noise=False))
    r.close()
    assert r.provider.closed
    with pytest.raises(ConfigError, match="neither contact_pose"):
        make_renderer("thumb", provider=object())
