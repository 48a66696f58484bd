"""The twin's geometry and contact mechanics, against hand-computed values and the paper's ranges."""

import numpy as np
import pytest

from microtac_farm.sim.twin.contact import (
    ContactParams,
    ContactPose,
    hertz_profiles,
    skin_displacement,
    solve_contact,
)
from microtac_farm.sim.twin.geometry import MicroTacDesign, lattice_to_dome, make_sensor_params, pin_rings

P = ContactParams()


def test_217_pins_a_centre_and_8_rings_of_6i():
    pins = pin_rings(8, 1.95)
    assert pins.shape == (217, 2)
    r = np.round(np.linalg.norm(pins, axis=1) / 1.95).astype(int)
    assert [int((r == i).sum()) for i in range(9)] == [1] + [6 * i for i in range(1, 9)]
    dirs = lattice_to_dome(pins, 10.5)
    assert np.allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert np.degrees(np.arccos(dirs[:, 2].min())) < 90  # every pin on the hemisphere


def test_marker_density_is_near_the_papers_31_per_cm2():
    d = MicroTacDesign()
    theta_max = 8 * d.pitch_mm / d.dome_radius_mm  # the outer ring's polar angle
    cap_area_cm2 = 2 * np.pi * d.dome_radius_mm**2 * (1 - np.cos(theta_max)) / 100
    assert 28 < 217 / cap_area_cm2 < 36


def test_normal_force_follows_the_hertz_law_over_the_papers_range():
    assert solve_contact(ContactPose(z_mm=4.0), P).fz_n == pytest.approx(12.0)
    assert solve_contact(ContactPose(z_mm=1.0), P).fz_n == pytest.approx(1.5)
    assert solve_contact(ContactPose(z_mm=0.0), P).fz_n == 0.0
    fz = [solve_contact(ContactPose(z_mm=z), P).fz_n for z in np.linspace(0, 4, 9)]
    assert np.all(np.diff(fz) > 0) and max(fz) == pytest.approx(12.0)
    c = solve_contact(ContactPose(z_mm=2.0), P)
    assert c.radius_mm == pytest.approx(np.sqrt(10.5 * 2.0))


def test_small_shear_is_elastic_with_the_tangential_stiffness():
    c = solve_contact(ContactPose(z_mm=2.0, x_mm=0.01), P)
    assert c.fx_n / 0.01 == pytest.approx(1.7, rel=0.01)  # k_t at z = 2 mm
    assert c.fy_n == 0 and not c.slipping and c.stick_radius_mm > 0.99 * c.radius_mm


def test_shear_of_2mm_gives_about_4n_before_slip():
    fx = [solve_contact(ContactPose(z_mm=z, x_mm=2.0), P).fx_n for z in (2.5, 3.0, 3.5)]
    assert all(3.0 < f < 5.0 for f in fx)
    assert not any(solve_contact(ContactPose(z_mm=z, x_mm=2.0), P).slipping for z in (2.5, 3.0, 3.5))


def test_mindlin_partial_slip_then_gross_slip_at_the_coulomb_limit():
    z = 1.0
    mu_n = 1.0 * 1.5
    s_star = 1.5 * mu_n / (1.7 * np.sqrt(0.5))  # k_t = 1.7 N/mm at 2 mm, times sqrt(z / 2 mm)
    partial = solve_contact(ContactPose(z_mm=z, x_mm=0.5 * s_star), P)
    assert partial.fx_n == pytest.approx(mu_n * (1 - 0.5**1.5))
    assert 0 < partial.stick_radius_mm < partial.radius_mm
    slid = solve_contact(ContactPose(z_mm=z, x_mm=-2.0, y_mm=0.0), P)
    assert slid.slipping and slid.fx_n == pytest.approx(-mu_n) and slid.stick_radius_mm == 0
    assert slid.slip_mm == pytest.approx(2.0 - s_star)
    assert np.linalg.norm(slid.elastic_shear_mm) == pytest.approx(s_star)  # the skin stays at s*
    # the force never exceeds friction, in any direction
    for angle in np.linspace(0, 2 * np.pi, 8):
        c = solve_contact(ContactPose(z_mm=z, x_mm=3 * np.cos(angle), y_mm=3 * np.sin(angle)), P)
        assert np.hypot(c.fx_n, c.fy_n) <= mu_n + 1e-9


def test_hertz_profiles_match_at_the_patch_edge_and_decay_outside():
    radial, normal = hertz_profiles(np.array([0.0, 0.5, 1.0, 2.0, 4.0]))
    assert normal[0] == pytest.approx(1.0) and normal[2] == pytest.approx(0.5)
    assert radial[2] == pytest.approx(1.0) and radial[3] == pytest.approx(0.5)
    assert np.all(np.diff(normal) < 0) and radial[0] == pytest.approx(0.0, abs=1e-6)


def _dirs():
    return lattice_to_dome(pin_rings(8, 1.95), 10.5)


def test_indentation_pushes_markers_out_from_the_patch_and_in_towards_the_camera():
    dirs = _dirs()
    c = solve_contact(ContactPose(z_mm=3.0), P)
    tangential, inward = skin_displacement(dirs, c)
    radial_xy = (tangential[:, :2] * dirs[:, :2]).sum(axis=1)
    ring1 = slice(1, 7)
    assert np.all(radial_xy[ring1] > 0)  # outward
    assert inward[0] == pytest.approx(3.0) and np.all(inward[1:] < 3.0)


def test_tilt_moves_the_patch_off_centre():
    c = solve_contact(ContactPose(z_mm=2.0, alpha_deg=15.0), P)
    dirs = _dirs()
    _t, inward = skin_displacement(dirs, c)
    deepest = dirs[np.argmax(inward)]
    assert deepest[1] < -0.15  # rotation about +x tips the patch towards -y
    assert np.degrees(np.arccos(c.normal_axis[2])) == pytest.approx(15.0)


def test_shear_displacement_grows_then_saturates_at_slip():
    dirs = _dirs()
    mags = []
    for s in np.linspace(0, 4, 17):
        t, _ = skin_displacement(dirs, solve_contact(ContactPose(z_mm=1.0, x_mm=s), P))
        t0, _ = skin_displacement(dirs, solve_contact(ContactPose(z_mm=1.0), P))
        mags.append(np.linalg.norm(t - t0, axis=1).mean())
    mags = np.asarray(mags)
    assert np.all(np.diff(mags[:5]) > 0)
    assert mags[-1] == pytest.approx(mags[-4], rel=1e-6)  # past slip nothing more moves


def test_five_sensors_differ_by_seed_and_are_reproducible():
    a, b = make_sensor_params("index"), make_sensor_params("index")
    assert np.array_equal(a.pin_offsets_mm, b.pin_offsets_mm) and a.camera_offset_px == b.camera_offset_px
    c = make_sensor_params("thumb")
    assert c.camera_offset_px != a.camera_offset_px and not np.array_equal(c.pin_offsets_mm, a.pin_offsets_mm)
    nominal = make_sensor_params("index", variation=0.0)
    assert nominal.stiffness_scale == 1.0 and nominal.camera_offset_px == (0.0, 0.0)
    for f in ("thumb", "index", "middle", "ring", "little"):  # one design: small deviations only
        p = make_sensor_params(f)
        assert abs(p.stiffness_scale - 1) <= 0.1 and max(map(abs, p.camera_offset_px)) <= 15


def test_surface_rotation_is_scipys_fixed_axis_xy_euler():
    from scipy.spatial.transform import Rotation

    from microtac_farm.sim.twin.contact import surface_rotation

    for alpha, beta in np.random.default_rng(0).uniform(-40.0, 40.0, (50, 2)):
        expected = Rotation.from_euler("xy", [alpha, beta], degrees=True).as_matrix()
        np.testing.assert_allclose(surface_rotation(alpha, beta), expected, atol=1e-12)
