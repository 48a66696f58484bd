import pytest

from microtac_farm.common.errors import ConfigError
from microtac_farm.node.config import load_sensor_config


def _write(tmp_path, text):
    p = tmp_path / "sensor.yaml"
    p.write_text(text)
    return p


def test_shipped_configs_load_and_resolve_paths_against_their_folder():
    from tests.helpers import REPO

    for finger in ("thumb", "index", "middle", "ring", "little"):
        cfg = load_sensor_config(REPO / "configs" / "sensors" / f"{finger}.yaml")
        assert cfg.finger == finger
        assert cfg.object_id == f"microtac.sensor.{finger}"
        assert cfg.source.path == str(REPO / "recordings" / finger)
        assert cfg.source.rate_hz is None  # the recorded time_s column
        assert cfg.reference == str(REPO / "recordings" / finger / "processed_images" / "image_0.png")
        assert cfg.processing.size == (160, 90)  # the shipped models' input
        assert cfg.model.weights == str(REPO / "weights" / finger / "model.pt")


def test_malformed_yaml_names_file_and_line(tmp_path):
    p = _write(tmp_path, "finger: index\nsource:\n  type: replay\n   path: [unclosed\n")
    with pytest.raises(ConfigError) as err:
        load_sensor_config(p)
    assert str(p) in str(err.value) and "line" in str(err.value)


@pytest.mark.parametrize("text, expected", [
    ("finger: index\n", "missing required key 'source'"),
    ("finger: pinky\nsource: {type: replay, path: x, rate_hz: 60}\n", "finger 'pinky'"),
    ("finger: index\nsource: {type: replay, path: x, rate_hz: fast}\n", "key 'rate_hz'"),
    ("finger: index\nsource: {type: replay, path: x, colour: red}\n", "unknown key(s) ['colour']"),
    ("finger: index\nsource: {type: webcam}\n",
     "key 'type' is 'webcam', not one of ['camera', 'replay', 'simulated']"),
    ("finger: index\nsource: {type: camera}\n", "key 'source' (camera): missing required key 'device'"),
    # each source type takes its own keys only
    ("finger: index\nsource: {type: replay, path: x, device: 0, fps: 30, renderer: 'a:b'}\n",
     "key 'source' (replay): unknown key(s) ['device', 'fps', 'renderer']"),
    ("finger: index\nsource: {type: camera, device: 0, path: x}\n", "(camera): unknown key(s) ['path']"),
    ("finger: index\nsource: {type: simulated, script: {}, loop: true}\n",
     "(simulated): unknown key(s) ['loop']"),
    ("finger: index\nsource: {type: simulated, rate_hz: 60}\n", "exactly one of world"),
    ("finger: index\nsource: {type: simulated, world: {}, script: {}}\n", "exactly one of world"),
    ("finger: index\nsource: {type: simulated, world: {ns_port: x}}\n", "key 'world': key 'ns_port'"),
    ("finger: index\nsource: [replay]\n", "key 'source': expected a mapping"),
    ("finger: index\nsource: {type: replay, path: x}\nprocessing: {bbox: [10, 10, 5, 20]}\n", "bbox"),
    ("finger: index\nsource: {type: replay, path: x}\nprocessing: {size: [240]}\n", "key 'size'"),
    ("finger: index\nsource: {type: replay, path: x}\nnode: {host: 0.0.0.0}\n", "never 0.0.0.0"),
    ("finger: index\nsource: {type: replay, path: x}\nnode: {opencv_threads: -1}\n",
     "opencv_threads must be"),
    ("- just\n- a list\n", "expected a mapping"),
])
def test_invalid_configs_say_what_is_wrong(tmp_path, text, expected):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_sensor_config(p)
    assert expected in str(err.value)
    assert str(p) in str(err.value)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nowhere.yaml"):
        load_sensor_config(tmp_path / "nowhere.yaml")


def test_overrides_merge_over_the_file(tmp_path):
    p = _write(tmp_path, "finger: ring\nsource: {type: replay, path: rec, rate_hz: 60}\n")
    cfg = load_sensor_config(p, {"source": {"rate_hz": 30}, "node": {"port": 9999}})
    assert cfg.source.rate_hz == 30.0 and cfg.node.port == 9999
    assert cfg.source.path == str(tmp_path / "rec")


def test_a_node_runs_opencv_with_the_threads_its_config_gives():
    import cv2

    from microtac_farm.node.daemon import set_opencv_threads

    before = cv2.getNumThreads()
    try:
        set_opencv_threads(1)
        assert cv2.getNumThreads() == 1
        set_opencv_threads(0)  # 0 leaves OpenCV's setting as it is
        assert cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(before)
