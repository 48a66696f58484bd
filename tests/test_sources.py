import numpy as np
import pytest

from microtac_farm.common.errors import CorruptFrameError, FrameError, SourceClosedError, StaleFrameError
from microtac_farm.common.recordings import load_frame, read_recording, write_recording
from microtac_farm.node.config import ScriptContactConfig, SimulatedSourceConfig
from microtac_farm.node.sources import build_source
from microtac_farm.node.sources.replay import ReplaySource
from microtac_farm.node.sources.simulated import SimulatedSource
from tests.helpers import CR_TRAIN, needs_real_data, synthetic_frames


def test_replay_reads_lab_layout_in_collection_order(recording):
    rec = read_recording(recording)
    assert len(rec) == 120
    assert [p.name for p in rec.images[:3]] == ["image_1.png", "image_2.png", "image_3.png"]
    assert rec.reference_image is not None and rec.reference_image.name == "image_0.png"
    with ReplaySource("index", str(recording), rate_hz=200, loop=False) as src:
        frames = list(src.frames(timeout_s=2))
    # a reader always gets the newest frame (a slow reader may skip some), in recorded order
    assert all(f.tag == f"image_{f.index + 1}.png" for f in frames)
    assert frames[-1].index == 119 and frames[-1].tag == "image_120.png"
    times = np.array([f.capture_time_s for f in frames])
    assert np.all(np.diff(times) > 0) and np.all(np.diff([f.index for f in frames]) > 0)
    # paced at the configured rate: 120 frames at 200 Hz span ~0.6 s, not a burst
    assert times[-1] - times[0] > 0.5


def test_replay_loops_and_starts_at_offset(recording):
    # frame k of a replay started at file 118 of 120 is file (118 + k) mod 120, looping (frames 2 on
    # are the files from the start again); a reader that falls behind (a loaded machine) skips
    # frames by design, so each frame is checked by its index
    got = []
    with ReplaySource("thumb", str(recording), rate_hz=50, loop=True, start=118) as src:
        while not got or got[-1].index < 4:
            got.append(src.next_frame(got[-1].index if got else -1, timeout_s=2))
    assert [f.tag for f in got] == [f"image_{(118 + f.index) % 120 + 1}.png" for f in got]


def test_replay_at_recorded_timestamps(tmp_path):
    frames = synthetic_frames(6)
    times = [10.0, 10.05, 10.10, 10.30, 10.35, 10.40]  # a 200 ms gap in the middle
    write_recording(tmp_path, frames, times_s=times)
    with ReplaySource("ring", str(tmp_path), rate_hz=None, loop=False) as src:
        got = list(src.frames(timeout_s=2))
    t = np.array([f.capture_time_s for f in got]) - got[0].capture_time_s
    assert len(got) == 6
    assert np.allclose(t, np.array(times) - times[0], atol=0.03)


def test_replay_without_timestamps_needs_a_rate(recording):
    with pytest.raises(FrameError, match="rate_hz must be set"):
        ReplaySource("ring", str(recording), rate_hz=None)


def test_replay_end_closes_readers(tmp_path):
    write_recording(tmp_path, synthetic_frames(2))
    with ReplaySource("ring", str(tmp_path), rate_hz=100, loop=False) as src:
        src.next_frame(-1, 2)
        src.next_frame(0, 2)
        with pytest.raises(SourceClosedError, match="end of"):
            src.next_frame(1, 2)


def test_corrupt_frame_is_named_skipped_and_counted(tmp_path):
    write_recording(tmp_path, synthetic_frames(4))
    bad = tmp_path / "processed_images" / "image_2.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    with pytest.raises(CorruptFrameError, match="image_2.png"):
        load_frame(bad)
    with ReplaySource("middle", str(tmp_path), rate_hz=20, loop=False) as src:
        tags = [f.tag for f in src.frames(timeout_s=2)]
    assert tags == ["image_1.png", "image_3.png", "image_4.png"]
    assert src.frame_errors == 1 and "image_2.png" in src.last_error


def test_missing_listed_image_is_named(tmp_path):
    write_recording(tmp_path, synthetic_frames(3))
    (tmp_path / "processed_images" / "image_3.png").unlink()
    with pytest.raises(FrameError, match="image_3.png"):
        read_recording(tmp_path)


def test_latest_refuses_an_old_frame(tmp_path):
    write_recording(tmp_path, synthetic_frames(1))
    with ReplaySource("little", str(tmp_path), rate_hz=50, loop=False) as src:
        frame = src.next_frame(-1, 2)
        assert src.latest(max_age_s=5).index == frame.index
        import time

        time.sleep(0.06)
        with pytest.raises((StaleFrameError, SourceClosedError)):
            src.latest(max_age_s=0.02)


@needs_real_data()
def test_replay_of_real_tactip_folder():
    with ReplaySource("index", str(CR_TRAIN), rate_hz=120) as src:
        frame = src.next_frame(timeout_s=2)
    assert frame.image.shape == (420, 420) and frame.image.dtype == np.uint8


class _Moving:
    def __init__(self, finger, width=64):
        self.finger, self.width, self.calls, self.closed = finger, width, 0, False

    def render(self, time_s):
        self.calls += 1
        img = np.zeros((36, self.width), np.uint8)
        img[:, self.calls % self.width] = 255
        return img

    def close(self):
        self.closed = True


def make_moving(finger, width=64):
    return _Moving(finger, width)


def test_simulated_source_paces_a_renderer_and_closes_it():
    renderer = _Moving("index")
    with SimulatedSource("index", renderer, rate_hz=100) as src:
        a = src.next_frame(timeout_s=1)
        b = src.next_frame(a.index, timeout_s=1)
    assert b.index > a.index and not np.array_equal(a.image, b.image)
    assert renderer.closed


def test_a_simulated_source_config_builds_the_twin_renderer():
    cfg = SimulatedSourceConfig(rate_hz=100.0, script=ScriptContactConfig(script="tap", period_s=1.0))
    with build_source("ring", cfg) as src:
        frame = src.next_frame(timeout_s=2)
    assert frame.image.shape == (720, 1280) and src.renderer.finger == "ring"
    assert src.renderer.provider.script == "tap" and src.rate_hz == 100.0


def test_preloaded_replay_serves_the_same_frames(recording):
    with ReplaySource("index", str(recording), rate_hz=100, loop=False, preload=True) as src:
        frame = src.next_frame(-1, timeout_s=2)
    assert np.array_equal(frame.image, load_frame(recording / "processed_images" / frame.tag))


def test_preload_names_a_corrupt_frame_at_start(tmp_path):
    write_recording(tmp_path, synthetic_frames(3))
    (tmp_path / "processed_images" / "image_2.png").write_bytes(b"nope")
    with pytest.raises(CorruptFrameError, match="image_2.png"):
        ReplaySource("index", str(tmp_path), rate_hz=10, preload=True).start()


def test_a_replay_that_fits_in_memory_is_preloaded_by_default_and_never_decodes_again(tmp_path):
    frames = synthetic_frames(6)
    write_recording(tmp_path, frames)
    with ReplaySource("index", str(tmp_path), rate_hz=200, loop=True) as src:
        assert src.preloaded
        seen = [src.next_frame(-1, timeout_s=2)]
        while len(seen) < 13:
            seen.append(src.next_frame(seen[-1].index, timeout_s=2))
        health = src.health()
    assert health["decodes"] == 0 and health["kept_frames"] == 6
    names = [path.name for path in read_recording(tmp_path).images]
    for frame in seen:  # two laps and more: frame i is the recording's frame i mod 6, as decoded
        assert frame.tag == names[frame.index % 6]
        assert np.array_equal(frame.image, load_frame(tmp_path / "processed_images" / frame.tag))
    assert seen[-1].index >= 12
    with pytest.raises(ValueError):
        seen[0].image[0, 0] = 0  # shared by every reading of that frame: read-only


def test_a_replay_too_big_to_preload_keeps_frames_as_it_decodes_them_up_to_the_limit(tmp_path):
    frames = synthetic_frames(6)
    write_recording(tmp_path, frames)
    limit = 3 * frames[0].nbytes  # room for three frames of six
    with ReplaySource("index", str(tmp_path), rate_hz=200, loop=True, cache_limit_bytes=limit) as src:
        index = -1
        for _ in range(12):  # two laps
            index = src.next_frame(index, timeout_s=2).index
        health = src.health()
    assert not src.preloaded and health["kept_frames"] == 3
    assert health["decodes"] == 6 + 3  # the first lap decodes all six, the second the three not kept


def test_preload_false_decodes_every_frame_it_serves(tmp_path):
    write_recording(tmp_path, synthetic_frames(3))
    with ReplaySource("index", str(tmp_path), rate_hz=200, loop=False, preload=False,
                      cache_limit_bytes=0) as src:
        index = -1
        for _ in range(3):
            index = src.next_frame(index, timeout_s=2).index
        assert src.health()["decodes"] == 3 and not src.preloaded


def test_simulated_frames_are_stamped_at_their_exposure_not_after_their_rendering():
    # A frame shows the contact of the moment its renderer was asked for; a loaded machine takes
    # milliseconds to draw it, and that time is part of the reading's age (the control loop
    # refuses readings by their age), as a real camera's readout is.
    import time

    class Slow:
        def __init__(self):
            self.asked = []

        def render(self, time_s):
            self.asked.append(time_s)
            time.sleep(0.03)
            return np.full((9, 16), 40, np.uint8)

    renderer = Slow()
    with SimulatedSource("index", renderer, rate_hz=20) as src:
        frames = [src.next_frame(after_index=i - 1, timeout_s=2) for i in range(3)]
    for frame in frames:  # stamped after the rendering, each would be 30 ms later than asked
        assert frame.capture_time_s == renderer.asked[frame.index]
