import numpy as np
import pytest
from skimage.metrics import structural_similarity

from microtac_farm.common.recordings import load_frame
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.processing import SSIMReference, process_frame, ssim
from microtac_farm.node.processing.pipeline import circle_mask, crop
from tests.helpers import CR_TRAIN, TACTIP_REAL, needs_real_data, synthetic_frames


def test_default_pipeline_gives_240x135_grey():
    frame = synthetic_frames(1, 1280, 720)[0]
    out = process_frame(frame, ProcessingConfig())
    assert out.shape == (135, 240) and out.dtype == np.uint8 and out.flags.c_contiguous


def test_crop_then_resize_uses_the_box():
    frame = np.zeros((720, 1280), np.uint8)
    frame[100:200, 300:500] = 200  # a bright block exactly the crop box
    out = process_frame(frame, ProcessingConfig(bbox=(300, 100, 500, 200), size=(20, 10)))
    assert out.shape == (10, 20) and out.min() == 200


def test_bilinear_matches_a_hand_computed_downsample():
    # halving with bilinear (OpenCV's pixel-centre convention) averages each 2x2 block
    img = np.arange(16, dtype=np.uint8).reshape(4, 4) * 10
    out = process_frame(img, ProcessingConfig(size=(2, 2)))
    expected = np.array([[(0 + 10 + 40 + 50) / 4, (20 + 30 + 60 + 70) / 4],
                         [(80 + 90 + 120 + 130) / 4, (100 + 110 + 140 + 150) / 4]])
    assert np.abs(out - expected).max() <= 1


def test_crop_outside_frame_is_an_error():
    with pytest.raises(ValueError, match="outside the 100x50 frame"):
        crop(np.zeros((50, 100), np.uint8), (0, 0, 120, 40))


def test_circle_mask_zeros_the_corners_only():
    out = circle_mask(np.full((101, 101), 255, np.uint8), 50)
    assert out[0, 0] == 0 and out[50, 50] == 255 and out[50, 0] == 255 and out[0, 50] == 255


def test_threshold_gives_binary_image():
    frame = synthetic_frames(1, 320, 180)[0]
    out = process_frame(frame, ProcessingConfig(threshold=(61, 5), size=(160, 90),
                                                interpolation="nearest"))
    assert set(np.unique(out)) <= {0, 255}


def test_ssim_matches_skimage_on_synthetic_frames():
    a, b = (process_frame(f, ProcessingConfig()) for f in synthetic_frames(2, 640, 360)[::1])
    assert abs(ssim(a, b) - structural_similarity(a, b, data_range=255)) < 1e-5
    assert ssim(a, a) == pytest.approx(1.0)


@needs_real_data()
@pytest.mark.parametrize("sensor", ["cr_tactip", "franka_tactip_1"])
def test_ssim_matches_skimage_on_real_tactip_frames(sensor):
    folder = TACTIP_REAL / sensor / "train" / "processed_images"
    names = sorted(p.name for p in folder.glob("image_*.png"))[:12]
    params = ProcessingConfig()  # the node's default: grey, bilinear 240x135
    frames = [process_frame(load_frame(folder / n), params) for n in names]
    ref = SSIMReference(frames[0])
    for f in frames[1:]:
        assert abs(ref.score(f) - structural_similarity(frames[0], f, data_range=255)) < 1e-3


@needs_real_data()
def test_ssim_falls_with_contact_depth_on_real_frames():
    # cr_tactip's image_0 is the no-contact reference; deeper taps deform the skin more
    from microtac_farm.common.recordings import read_recording

    rec = read_recording(CR_TRAIN)
    z = rec.column("pose_z")
    ref = SSIMReference(process_frame(load_frame(rec.reference_image), ProcessingConfig()))
    order = np.argsort(z)
    shallow = [ref.score(process_frame(load_frame(rec.images[i]), ProcessingConfig())) for i in order[:20]]
    deep = [ref.score(process_frame(load_frame(rec.images[i]), ProcessingConfig())) for i in order[-20:]]
    assert np.mean(shallow) > np.mean(deep)
