"""Rendering: the frames the twin's camera sees, and the five fingertips' differences."""

import numpy as np
import pytest

from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.processing import SSIMReference, process_frame
from microtac_farm.sim.twin import ContactPose, TwinSensor, make_sensor_params

FINGERS = ("thumb", "index", "middle", "ring", "little")


@pytest.fixture(scope="module")
def twins():
    return {f: TwinSensor(make_sensor_params(f)) for f in FINGERS}


def test_frames_are_1280x720_white_markers_on_dark_skin(twins):
    twin = twins["index"]
    ref = twin.reference_frame()
    assert ref.shape == (720, 1280) and ref.dtype == np.uint8
    cx, cy = twin.reference_markers_px[0].round().astype(int)
    assert ref[cy, cx] > 150  # the centre marker is white
    assert np.median(ref) < 60  # the skin and the surround are dark
    assert np.all((twin.reference_markers_px > 0) & (twin.reference_markers_px < [1280, 720]))


def test_forces_returned_are_the_ones_rendered(twins):
    twin = twins["middle"]
    frame, contact = twin.observe(ContactPose(z_mm=2.5, x_mm=1.0), add_noise=False)
    assert np.array_equal(frame, twin.render_contact(contact, add_noise=False))
    assert contact.fz_n == pytest.approx(twin.contact_params.normal_stiffness_n_per_mm15 * 2.5**1.5)


def test_ssim_to_the_reference_falls_with_depth(twins):
    twin = twins["ring"]
    params = ProcessingConfig()
    ref = SSIMReference(process_frame(twin.reference_frame(), params))
    scores = [ref.score(process_frame(twin.observe(ContactPose(z_mm=z))[0], params))
              for z in (0.0, 0.5, 1.0, 2.0, 3.0, 4.0)]
    assert np.all(np.diff(scores) < 0) and scores[0] > 0.95


def test_the_five_sensors_are_one_design_but_not_the_same_image(twins):
    params = ProcessingConfig()
    refs = {f: process_frame(t.reference_frame(), params) for f, t in twins.items()}
    own = SSIMReference(refs["index"])
    for f in FINGERS:
        if f != "index":
            score = own.score(refs[f])
            assert 0.2 < score < 0.9, f  # visibly different sensors, same marker pattern
    forces = {f: t.observe(ContactPose(z_mm=3.0))[1].fz_n for f, t in twins.items()}
    assert 0.85 * 7.79 < min(forces.values()) < max(forces.values()) < 1.15 * 7.79
    assert len({round(v, 3) for v in forces.values()}) == 5  # each skin has its own stiffness


def _dataset(twin, n, seed):
    rng = np.random.default_rng(seed)
    x, y = [], []
    for _ in range(n):
        pose = ContactPose(z_mm=rng.uniform(0.5, 4), alpha_deg=rng.uniform(-20, 20),
                           beta_deg=rng.uniform(-20, 20), x_mm=rng.uniform(-2, 2), y_mm=rng.uniform(-2, 2))
        frame, c = twin.observe(pose)
        small = process_frame(frame, ProcessingConfig(size=(48, 27), interpolation="area"))
        x.append(small.ravel() / 255.0)
        y.append([pose.z_mm, c.fz_n])
    return np.asarray(x), np.asarray(y)


@pytest.mark.slow
def test_a_model_fitted_on_one_sensor_is_worse_on_another(twins):
    """The reason for the paper's transfer learning, with a ridge regression as the model."""
    xa, ya = _dataset(twins["index"], 500, 0)
    xt, yt = _dataset(twins["index"], 150, 1)
    xb, yb = _dataset(twins["little"], 150, 2)
    mean = xa.mean(axis=0)
    a = xa - mean
    w = np.linalg.solve(a.T @ a + 1.0 * np.eye(a.shape[1]), a.T @ (ya - ya.mean(axis=0)))

    def mae(x, y):
        return np.abs((x - mean) @ w + ya.mean(axis=0) - y).mean(axis=0)

    own, other = mae(xt, yt), mae(xb, yb)
    assert np.all(other > 1.5 * own), (own, other)


def test_camera_noise_never_repeats_from_frame_to_frame_and_is_reproducible():
    # A camera whose noise came back every few frames would let a shear rate taken over a multiple
    # of that period difference the noise away, and flatter every controller tuned on it.
    twin, again = TwinSensor(make_sensor_params("thumb")), TwinSensor(make_sensor_params("thumb"))
    clean = twin.reference_frame()
    frames = [twin.reference_frame(add_noise=True) for _ in range(25)]
    assert all(np.array_equal(f, again.reference_frame(add_noise=True)) for f in frames)  # the seed's stream
    noise = [f.astype(np.int16) - clean for f in frames]
    assert all(1.5 < float(np.std(n)) < 2.5 for n in noise)  # sd 2 grey levels, a little clipped
    for lag in range(1, 25):
        for i in range(25 - lag):
            assert not np.array_equal(noise[i], noise[i + lag]), (i, lag)


def test_camera_noise_added_in_uint8_parts_is_the_clipped_int16_sum_bit_for_bit():
    # The node adds the noise as two saturating uint8 operations (a third of the cost of widening
    # the frame to int16); it must give the frame the int16 sum would, clipped at both ends, and
    # walk the same stream of fields and offsets as next().
    import cv2

    from microtac_farm.sim.twin.sensor import CameraNoise

    shape = (72, 128)
    frame = np.tile(np.array([0, 1, 2, 3, 128, 252, 253, 254, 255], dtype=np.uint8), 1024)[:72 * 128]
    frame = frame.reshape(shape)
    wide = CameraNoise(shape, std=6.0, seed=[3, 4], fields=3, margin_px=8)
    parts = CameraNoise(shape, std=6.0, seed=[3, 4], fields=3, margin_px=8)
    for _ in range(12):
        expected = cv2.add(frame.astype(np.int16), wide.next(), dtype=cv2.CV_8U)
        got = parts.add_next(frame)
        assert got.dtype == np.uint8 and np.array_equal(got, expected)
    assert np.any(expected == 0) and np.any(expected == 255)  # both ends were clipped
    for index in (-2, 0, 7):  # frame by index (the collection rig's frames), the same way
        expected = cv2.add(frame.astype(np.int16), wide.at(index), dtype=cv2.CV_8U)
        assert np.array_equal(parts.add_at(frame, index), expected)


def test_camera_noise_held_as_its_uint8_parts_gives_the_int16_fields_it_was_drawn_as():
    # The int16 fields are kept only where the uint8 parts cannot hold them (|value| > 255):
    # at() gives the drawn values either way, and the same frame noise whatever the std.
    from microtac_farm.sim.twin.sensor import CameraNoise

    shape = (40, 64)
    for std in (6.0, 400.0):
        noise = CameraNoise(shape, std=std, seed=[5], fields=3, margin_px=8)
        rng = np.random.default_rng([5])
        drawn = [rng.normal(0, std, (48, 72)).astype(np.int16) for _ in range(3)]
        assert all((f is None) == (std == 6.0) for f in noise._fields)
        for index in (-1, 0, 3, 11):
            k, dy, dx = noise._pick(noise._indexed(index))
            got = noise.at(index)
            assert got.dtype == np.int16 and np.array_equal(got, drawn[k][dy:dy + 40, dx:dx + 64])


def test_a_contact_that_has_not_moved_draws_the_same_frame_without_drawing_it_again():
    # A grasp at rest, or a fingertip out of contact, asks for the same markers frame after frame;
    # the twin reuses the markers it drew (to the 1/16 px cv2 draws them at), and the frames are
    # the ones drawing them afresh gives, noise and all.
    still, fresh = TwinSensor(make_sensor_params("ring")), TwinSensor(make_sensor_params("ring"))
    pose = ContactPose(z_mm=1.2, x_mm=0.3)
    frames = [still.observe(pose)[0] for _ in range(4)]
    assert still.markers_drawn == 1
    for frame in frames:
        fresh._clean = None  # draw every time
        assert np.array_equal(frame, fresh.observe(pose)[0])
    assert fresh.markers_drawn == 4
    clean = still.render_contact(still.observe(pose)[1], add_noise=False)
    clean[:] = 0  # a caller's frame is its own: the kept markers are not touched
    assert np.array_equal(still.render_contact(still.observe(pose)[1], add_noise=False),
                          fresh.render_contact(fresh.observe(pose)[1], add_noise=False))
    still.observe(ContactPose(z_mm=1.2, x_mm=0.35))
    assert still.markers_drawn == 2  # it moved: drawn again


def test_redrawing_only_the_markers_that_moved_gives_the_frame_drawing_them_all_gives():
    # A grasp that creeps moves a few markers a frame by 1/16 px or more; the twin puts the
    # background back under those and draws them again, and the frame is the full drawing's, to
    # the bit, through small and large moves alike.
    part, whole = TwinSensor(make_sensor_params("index")), TwinSensor(make_sensor_params("index"))
    rng = np.random.default_rng(7)
    z, x = 1.0, 0.2
    for i in range(200):
        if i % 50 == 49:
            z, x = rng.uniform(0.2, 3.5), rng.normal(0.0, 0.8)  # a jump: everything moves
        else:
            z, x = z + rng.normal(0.0, 0.0005), x + rng.normal(0.0, 0.0003)
        pose = ContactPose(z_mm=max(z, 0.0), x_mm=x, alpha_deg=2.0, beta_deg=-3.0)
        whole._clean = None  # draw every marker every time
        assert np.array_equal(part.observe(pose, add_noise=False)[0], whole.observe(pose, add_noise=False)[0])
    assert part.markers_drawn_in_part > 100  # most frames took the short way
    assert part.markers_drawn_in_part < part.markers_drawn  # the jumps drew every marker
