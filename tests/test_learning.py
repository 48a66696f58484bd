"""Datasets and the training loop on small data made here (fast)."""

import numpy as np
import pytest
import torch

from microtac_farm.common.recordings import write_recording
from microtac_farm.learning.datasets import concat, load_dataset, split
from microtac_farm.learning.torch_data import TorchTactileDataset, random_shift
from microtac_farm.learning.training import TrainConfig, train
from microtac_farm.node.config import ProcessingConfig
from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN
from tests.helpers import CR_TRAIN, TACTIP_REAL, needs_real_data

SMALL = ProcessingConfig(size=(64, 36))
ARCH = CNNArchitecture(conv_filters=(4, 4, 4), dense_units=(16,), input_shape=(36, 64))


def make_tiny(root, seed=0, gain=50):
    """Frames whose brightness encodes z: a model can learn it in a few epochs."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0, 4, 64)
    frames = [np.full((36, 64), int(20 + gain * v), np.uint8) for v in z]
    cols = {"pose_z": z, "pose_Rx": rng.uniform(-20, 20, 64), "pose_Ry": np.zeros(64),
            "fx_n": np.zeros(64), "fy_n": np.zeros(64), "fz_n": 1.5 * z**1.5}
    write_recording(root, frames, labels={k: list(v) for k, v in cols.items()})
    return root


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return make_tiny(tmp_path_factory.mktemp("tiny"))


def test_load_dataset_keeps_physical_targets_and_scales_by_the_ranges(tiny):
    ds = load_dataset(tiny, preset="microtac", image_params=SMALL)
    assert ds.images.shape == (64, 36, 64) and ds.targets.shape == (64, 6)
    scaled = ds.scaled_targets()
    assert np.allclose(scaled[:, 0], ds.targets[:, 0] / 2 - 1)  # z in [0, 4] mm -> [-1, 1]
    assert np.allclose(scaled[:, 5], ds.targets[:, 5] / 6 - 1)  # Fz in [0, 12] N


def test_seeded_splits_are_disjoint_and_reproducible(tiny):
    ds = load_dataset(tiny, image_params=SMALL)
    a, b = split(ds, 0.75, seed=3)
    a2, _ = split(ds, 0.75, seed=3)
    assert len(a) == 48 and len(b) == 16 and not set(a.names) & set(b.names)
    assert a.names == a2.names
    assert len(concat([a, b])) == 64


def z_of(n):
    """The z (mm) of frame image_<n>.png in ``write_lab_folder``: a function of n that does not
    follow n's order (a collection sorted by a label is refused for a split by order)."""
    return (np.asarray(n, dtype=int) * 37 % 101) / 25


def write_lab_folder(root, numbers, times_s=None, z_mm=z_of):
    """A lab-layout folder whose frames are image_<n>.png for ``numbers``, each frame's brightness
    its number (so a frame can be told from its pixels), z = ``z_mm(n)``."""
    import csv

    import cv2

    (root / "processed_images").mkdir(parents=True)
    with open(root / "targets.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        cols = ["pose_z", "pose_Rx", "pose_Ry", "fx_n", "fy_n", "fz_n"]
        w.writerow(["sensor_image"] + (["time_s"] if times_s is not None else []) + cols)
        for i, n in enumerate(numbers):
            cv2.imwrite(str(root / "processed_images" / f"image_{n}.png"), np.full((36, 64), n, np.uint8))
            w.writerow([f"image_{n}.png"] + ([times_s[i]] if times_s is not None else [])
                       + [float(z_mm(n)), 0, 0, 0, 0, 0])
    return root


def test_collection_split_holds_out_the_last_frames_collected_and_is_disjoint(tmp_path):
    from microtac_farm.learning.datasets import collection_split

    numbers = np.random.default_rng(4).permutation(np.arange(1, 101))  # one collection of 100
    train = load_dataset(write_lab_folder(tmp_path / "train", numbers[:80]), image_params=SMALL)
    val = load_dataset(write_lab_folder(tmp_path / "val", numbers[80:]), image_params=SMALL)
    sp = collection_split(train, val, 0.2)
    assert sp.one_numbering and len(sp.train) == 64  # 80 % of the 80 training frames
    late_train = sorted(numbers[:80])[64:]  # the 16 training frames collected last
    assert sp.cut == late_train[0]
    assert sp.train.collected.max() < sp.cut <= sp.late.collected.min()
    assert sp.random.collected.max() < sp.cut
    parts = [set(sp.train.names), set(sp.random.names), set(sp.late.names)]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    assert set.union(*parts) == {f"image_{n}.png" for n in numbers}  # every frame used once
    assert set(sp.late.names) == {f"image_{n}.png" for n in numbers if n >= sp.cut}
    for part in (sp.train, sp.random, sp.late):  # images and targets travel with their names
        assert np.array_equal(part.images[:, 0, 0], part.collected.astype(np.uint8))
        assert np.allclose(part.targets[:, 0], z_of(part.collected))


def test_collection_split_orders_by_capture_time_and_keeps_separately_numbered_val(tmp_path):
    from microtac_farm.learning.datasets import collection_split

    numbers = np.arange(1, 41)
    times = list(np.linspace(10.0, 0.0, 40))  # numbered against the clock: time_s decides
    train = load_dataset(write_lab_folder(tmp_path / "train", numbers, times), image_params=SMALL)
    val = load_dataset(write_lab_folder(tmp_path / "val", numbers[:10]), image_params=SMALL)
    sp = collection_split(train, val, 0.25)
    assert not sp.one_numbering  # val/ reuses train/'s names: numbered apart, all of it is random
    assert sp.random.names == val.names
    assert set(sp.late.names) == {f"image_{n}.png" for n in range(1, 11)}  # the latest 10 in time
    assert len(sp.train) == 30 and not set(sp.train.names) & set(sp.late.names)


def test_collection_split_names_what_is_wrong(tiny, tmp_path):
    from dataclasses import replace

    from microtac_farm.learning.datasets import collection_split

    ds = load_dataset(tiny, image_params=SMALL)
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(ValueError, match="late_fraction"):
            collection_split(ds, ds, bad)
    with pytest.raises(ValueError, match="no late split"):
        collection_split(ds.subset([0]), ds, 0.2)
    with pytest.raises(ValueError, match="collection order"):
        collection_split(replace(ds, collected=None), ds, 0.2)
    train = load_dataset(write_lab_folder(tmp_path / "t", [1, 2, 3, 4, 5]), image_params=SMALL)
    val = load_dataset(write_lab_folder(tmp_path / "v", [9]), image_params=SMALL)
    with pytest.raises(ValueError, match="none is left for the random split"):
        collection_split(train, val, 0.2)


def _by_depth(n):
    """z that follows the image number, as franka_tactip_1's frames are numbered."""
    return np.asarray(n, dtype=float) / 25


def test_a_collection_sorted_by_a_label_is_refused_for_a_split_by_order(tmp_path):
    from microtac_farm.learning.datasets import (
        OrderFollowsLabel,
        blocked_split,
        collection_split,
        order_follows_label,
    )

    numbers = np.random.default_rng(6).permutation(np.arange(1, 101))
    train = load_dataset(write_lab_folder(tmp_path / "train", numbers[:80], z_mm=_by_depth),
                         image_params=SMALL)
    val = load_dataset(write_lab_folder(tmp_path / "val", numbers[80:], z_mm=_by_depth),
                       image_params=SMALL)
    name, rho = order_follows_label(train)
    assert name == "z" and rho == pytest.approx(1.0)
    for split_by_order in (collection_split, blocked_split):
        with pytest.raises(OrderFollowsLabel, match=r"train: the training frames' order .* follows z "
                                                     r"\(rank correlation \+1\.00 over 80 frames\).*"
                                                     r"--late-fraction 0"):
            split_by_order(train, val, 0.2)
    # asked for, the split holds out the deepest band: an extrapolation test, not another run
    sp = collection_split(train, val, 0.2, label_order_ok=True)
    assert sp.late.targets[:, 0].min() > sp.train.targets[:, 0].max()
    backwards = load_dataset(write_lab_folder(tmp_path / "back", numbers[:80],
                                              z_mm=lambda n: (101 - np.asarray(n)) / 25), image_params=SMALL)
    assert order_follows_label(backwards) == ("z", pytest.approx(-1.0))
    with pytest.raises(OrderFollowsLabel, match="rank correlation -1.00"):
        collection_split(backwards, val, 0.2)
    scrambled = load_dataset(write_lab_folder(tmp_path / "mixed", numbers[:80]), image_params=SMALL)
    assert order_follows_label(scrambled) is None
    assert order_follows_label(train.subset(np.arange(10))) is None  # too few frames to tell


def test_farm_eval_and_train_on_a_collection_sorted_by_depth(tmp_path, capsys, caplog):
    import json
    import logging

    from control_pc.cli import main
    from microtac_farm.node.model.weights import make_untrained_weights

    numbers = np.random.default_rng(7).permutation(np.arange(1, 101))
    sensor = tmp_path / "data" / "s"
    write_lab_folder(sensor / "train", numbers[:80], z_mm=_by_depth)
    write_lab_folder(sensor / "val", numbers[80:], z_mm=_by_depth)
    weights = make_untrained_weights(tmp_path / "w.pt", architecture=ARCH, image=SMALL)
    assert main(["eval", "--weights", str(weights), "--data", str(sensor), "--out", str(tmp_path / "o")]) == 0
    said = capsys.readouterr().out
    assert "no sets by collection order:" in said and "follows z" in said
    summary = json.loads(next((tmp_path / "o").glob("eval/*/summary.json")).read_text())
    assert set(summary["sets"]) == {"val"} and summary["n"] == 20  # val/ scored, nothing lost
    assert "follows z" in summary["no_late_sets"]
    bands = summary["by_depth"]  # five bands of the 20 validation frames' z, shallowest first
    assert [b["n"] for b in bands] == [4] * 5 and "by depth" in said
    assert next((tmp_path / "o").glob("eval/*/by_depth.png")).stat().st_size > 0
    assert all(a["high"] < b["low"] for a, b in zip(bands, bands[1:]))
    # one folder (no train/ beside it): all its frames, and no early/late split along z either
    assert main(["eval", "--weights", str(weights), "--data", str(sensor / "val"),
                 "--out", str(tmp_path / "v")]) == 0
    summary = json.loads(next((tmp_path / "v").glob("eval/*/summary.json")).read_text())
    assert set(summary["sets"]) == {"all"} and "evaluated frames' order" in summary["no_late_sets"]
    with caplog.at_level(logging.ERROR):
        assert main(["train", "--strategy", "individual", "--data", str(tmp_path / "data"), "--sensors", "s",
                     "--epochs", "1", "--filters", "4,4,4", "--dense", "16", "--size", "64,36",
                     "--out", str(tmp_path / "t")]) == 2
    message = " ".join(r.getMessage() for r in caplog.records)
    assert "--late-fraction 0.2:" in message and "follows z" in message
    assert not (tmp_path / "t").exists()


@needs_real_data()
def test_franka_frames_are_numbered_by_depth_and_cr_tactips_by_collection():
    from microtac_farm.learning.datasets import order_follows_label

    params = ProcessingConfig(size=(32, 32), interpolation="area")
    franka = load_dataset(TACTIP_REAL / "franka_tactip_1" / "train", "tactip_real", params)
    name, rho = order_follows_label(franka)
    assert name == "z" and rho > 0.99
    assert order_follows_label(load_dataset(CR_TRAIN, "tactip_real", params)) is None


def test_mae_by_band_scores_each_depth_band_on_its_own_frames():
    import doctest

    from microtac_farm.learning import evaluate as evaluate_module
    from microtac_farm.learning.evaluate import Scores, mae_by_band

    z = np.random.default_rng(8).uniform(0.5, 6.0, 100)
    targets = np.stack([z, np.zeros(100)], axis=1)
    predictions = np.stack([z, np.where(z < np.sort(z)[20], 1.0, 0.1)], axis=1)  # shallow: worse
    bands = mae_by_band(Scores(("z_mm", "shear_x_mm"), predictions, targets, ()), "z_mm", 5)
    assert [b["n"] for b in bands] == [20] * 5
    assert bands[0]["mae"]["shear_x_mm"] == pytest.approx(1.0)
    assert all(b["mae"]["shear_x_mm"] == pytest.approx(0.1) for b in bands[1:])
    assert bands[0]["low"] == z.min() and bands[-1]["high"] == z.max()
    with pytest.raises(ValueError, match="no target 'fz_n'"):
        mae_by_band(Scores(("z_mm",), targets[:, :1], targets[:, :1], ()), "fz_n")
    with pytest.raises(ValueError, match="200 bands of 100 frames"):
        mae_by_band(Scores(("z_mm",), targets[:, :1], targets[:, :1], ()), "z_mm", 200)
    result = doctest.testmod(evaluate_module)
    assert result.attempted > 0 and result.failed == 0


def test_missing_target_column_is_named(tmp_path):
    write_recording(tmp_path, [np.zeros((36, 64), np.uint8)], labels={"pose_z": [1.0]})
    with pytest.raises(Exception, match="fx_n"):
        load_dataset(tmp_path, preset="microtac", image_params=SMALL)


def test_random_shift_moves_the_image_within_bounds():
    img = np.zeros((10, 10), np.uint8)
    img[5, 5] = 255
    rng = np.random.default_rng(0)
    shifted = [np.argwhere(random_shift(img, 2, rng) == 255) for _ in range(20)]
    offsets = {tuple(s[0] - 5) for s in shifted if len(s)}
    assert len(offsets) > 1 and all(max(map(abs, o)) <= 2 for o in offsets)


def test_random_shift_moves_every_channel_of_an_image_as_one():
    img = np.zeros((3, 10, 10), np.uint8)
    img[:, 5, 5] = (50, 100, 255)
    rng = np.random.default_rng(1)
    for _ in range(20):
        shifted = random_shift(img, 2, rng)
        assert shifted.shape == img.shape
        spots = [np.argwhere(shifted[c] == v) for c, v in enumerate((50, 100, 255))]
        assert all(len(s) == 1 for s in spots) and all((s == spots[0]).all() for s in spots)


def test_noise_augmentation_draws_fresh_noise_of_the_given_sd_on_every_draw():
    images = np.full((2, 36, 64), 100, np.uint8)
    images[1] = 254  # near white: the noise is clipped at 255 as a camera's is
    ds = TorchTactileDataset(images, np.zeros((2, 6)), augment_noise_std=3.0, seed=4)
    first, second = ds[0][0].numpy() * 255, ds[0][0].numpy() * 255
    assert not np.allclose(first, second)  # a new draw each time the sample is read
    assert np.std(first - 100) == pytest.approx(3.0, rel=0.1)
    assert abs(np.mean(first - 100)) < 0.3
    assert (ds[1][0].numpy() * 255).max() <= 255.0 + 1e-3
    again = TorchTactileDataset(images, np.zeros((2, 6)), augment_noise_std=3.0, seed=4)
    assert np.array_equal(again[0][0].numpy() * 255, first)  # the same stream under the same seed
    clean = TorchTactileDataset(images, np.zeros((2, 6)))
    assert np.array_equal(clean[0][0].numpy() * 255, np.full((1, 36, 64), 100.0, np.float32))
    with pytest.raises(ValueError, match="augment_noise_std"):
        TorchTactileDataset(images, np.zeros((2, 6)), augment_noise_std=-1.0)


def test_training_reduces_the_loss_and_keeps_the_best_epoch(tiny):
    ds = load_dataset(tiny, image_params=SMALL)
    tr, va = split(ds, 0.75, seed=0)
    torch.manual_seed(0)
    model = PoseForceCNN(ARCH)
    result = train(model, tr, va, TrainConfig(epochs=8, lr=3e-3, augment_shift_px=0), progress=False)
    losses = [h["val_loss"] for h in result.history]
    assert min(losses) < losses[0]
    assert result.best_val_loss == pytest.approx(min(losses))
    assert result.history[result.best_epoch]["val_loss"] == result.best_val_loss


def test_channels_last_training_computes_the_same_gradients_and_saves_standard_weights(tiny):
    ds = load_dataset(tiny, image_params=SMALL)
    tr, va = split(ds, 0.75, seed=0)
    for layout in (False, True):
        cfg = TrainConfig(epochs=2, lr=3e-3, augment_shift_px=2, channels_last=layout)
        result = train(PoseForceCNN(ARCH), tr, va, cfg, progress=False)
        assert all(v.is_contiguous() for v in result.best_state.values())  # what save_weights expects
        assert all(h["train_images_per_s"] > 0 for h in result.history)
    # textured frames: the tiny set's are uniform, whose first-layer gradients batch norm cancels
    x = torch.rand(16, 1, 36, 64, generator=torch.Generator().manual_seed(0))
    y = torch.from_numpy(tr.scaled_targets()[:16])
    grads = {}
    for layout in (torch.contiguous_format, torch.channels_last):  # Adam's later steps amplify
        torch.manual_seed(0)  # rounding, so the layouts are compared on one step's arithmetic
        model = PoseForceCNN(ARCH).to(memory_format=layout)
        torch.nn.functional.mse_loss(model(x.contiguous(memory_format=layout)), y).backward()
        grads[layout] = {k: p.grad.clone() for k, p in model.named_parameters()}
    for key, g in grads[torch.contiguous_format].items():
        assert torch.allclose(g, grads[torch.channels_last][key], rtol=1e-3, atol=1e-6), key


def test_device_cuda_without_a_gpu_says_what_to_do():
    from microtac_farm.learning.training import resolve_device

    if torch.cuda.is_available():
        assert resolve_device("cuda").type == "cuda"
    else:
        with pytest.raises(RuntimeError, match="torch sees no CUDA GPU"):
            resolve_device("cuda")


@pytest.mark.skipif(not torch.cuda.is_available(),
                    reason="torch sees no CUDA GPU here (a CPU build of torch, or no GPU/driver)")
def test_training_on_cuda_learns_and_returns_cpu_weights(tiny):
    from microtac_farm.learning.training import model_scores

    ds = load_dataset(tiny, image_params=SMALL)
    tr, va = split(ds, 0.75, seed=0)
    torch.manual_seed(0)
    model = PoseForceCNN(ARCH)
    result = train(model, tr, va, TrainConfig(epochs=8, lr=3e-3, augment_shift_px=0, device="cuda"),
                   progress=False)
    losses = [h["val_loss"] for h in result.history]
    assert min(losses) < losses[0]
    assert all(v.device.type == "cpu" for v in result.best_state.values())
    model.load_state_dict(result.best_state)
    untrained = model_scores(PoseForceCNN(ARCH), va, "cuda").mae["z_mm"]
    assert model_scores(model, va, "cuda").mae["z_mm"] < untrained


def test_consistency_training_makes_the_outputs_less_sensitive_to_camera_noise(tiny):
    ds = load_dataset(tiny, image_params=SMALL)
    tr, va = split(ds, 0.75, seed=0)
    rng = np.random.default_rng(1)
    clean = torch.from_numpy(va.images[:4].astype(np.float32) / 255.0)[:, None]
    noisy = clean.repeat(16, 1, 1, 1) + torch.from_numpy(
        rng.normal(0.0, 1.0 / 255.0, (64, 1, 36, 64)).astype(np.float32))

    def scatter(weight):
        torch.manual_seed(0)
        model = PoseForceCNN(ARCH)
        cfg = TrainConfig(epochs=6, lr=3e-3, augment_shift_px=0, consistency_weight=weight)
        model.load_state_dict(train(model, tr, va, cfg, progress=False).best_state)
        with torch.inference_mode():
            out = model.eval()(noisy).reshape(16, 4, -1)
        return float(out.std(dim=0).mean())

    # these frames' z is their mean brightness, whose own noise no model can ignore; the term
    # takes out the rest (about half of the scatter here)
    assert scatter(1000.0) < 0.7 * scatter(0.0)


def test_training_config_names_what_is_wrong_and_the_train_loss_is_the_val_losss_measure(tiny):
    with pytest.raises(ValueError, match="epochs must be >= 1"):
        TrainConfig(epochs=0)
    with pytest.raises(ValueError, match="consistency_weight must be a finite number >= 0"):
        TrainConfig(consistency_weight=-1.0)
    with pytest.raises(ValueError, match="consistency_noise_std must be > 0"):
        TrainConfig(consistency_weight=10.0, consistency_noise_std=0.0)
    with pytest.raises(ValueError, match="plateau_factor"):
        TrainConfig(plateau_factor=0.0)
    TrainConfig(consistency_noise_std=0.0)  # no consistency term: its noise is not used
    ds = load_dataset(tiny, image_params=SMALL)
    tr, va = split(ds, 0.75, seed=0)
    torch.manual_seed(0)
    cfg = TrainConfig(epochs=1, lr=0.0, augment_shift_px=0, consistency_weight=1e6)
    model = PoseForceCNN(ARCH)
    for m in model.modules():  # lr 0 and frozen batch-norm statistics: the model cannot change
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = 0.0
    epoch = train(model, tr, va, cfg, progress=False).history[0]
    # the supervised loss alone, as val_loss measures it (a million times the consistency term
    # would swamp it), with the consistency term beside it on its own
    from microtac_farm.learning.training import evaluate_loss

    assert epoch["train_consistency"] > 0 and 1e6 * epoch["train_consistency"] > 100 * epoch["train_loss"]
    # within what batch statistics (training) against running ones (evaluation) make of it
    assert epoch["train_loss"] == pytest.approx(evaluate_loss(model, tr, "cpu"), rel=0.25)


def test_early_stopping_when_validation_stops_improving(tiny):
    ds = load_dataset(tiny, image_params=SMALL)
    tr, va = split(ds, 0.75, seed=0)
    model = PoseForceCNN(ARCH)
    for m in model.modules():  # frozen batch-norm statistics: with lr 0 nothing at all can change
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.momentum = 0.0
    result = train(model, tr, va,
                   TrainConfig(epochs=50, lr=0.0, early_stop_patience=2, augment_shift_px=0),
                   progress=False)  # nothing improves after the first epoch
    assert result.stopped_early and len(result.history) == 3


@needs_real_data()
def test_real_tactip_ranges_come_from_the_collection_parameters():
    ds = load_dataset(CR_TRAIN, preset="tactip_real", image_params=ProcessingConfig(size=(64, 64)),
                      limit=8)
    z = ds.labels[0]
    assert (z.low, z.high) == (1.0, 5.0)  # cr_tactip's pose_llims/ulims, not the preset's
    common = load_dataset(CR_TRAIN, preset="tactip_real", image_params=ProcessingConfig(size=(64, 64)),
                          limit=8, collection_ranges=False)
    assert (common.labels[0].low, common.labels[0].high) == (0.0, 6.0)  # the preset's, for aggregating


@pytest.fixture(scope="module")
def two_sensors(tmp_path_factory, tiny):
    """Two 'sensors' (different gains) in the layout `farm datasets` writes: <finger>/train, val."""
    root = tmp_path_factory.mktemp("two")
    for k, (finger, gain) in enumerate((("index", 50), ("ring", 40))):
        for j, part in enumerate(("train", "val")):
            make_tiny(root / finger / part, seed=10 * k + j, gain=gain)
    return root


@pytest.mark.parametrize("strategy", ["individual", "aggregate", "progressive", "transfer"])
def test_each_strategy_trains_a_model_per_sensor(two_sensors, strategy):
    from microtac_farm.learning.strategies import run_strategy

    data = {f: (load_dataset(two_sensors / f / "train", image_params=SMALL),
                load_dataset(two_sensors / f / "val", image_params=SMALL)) for f in ("index", "ring")}
    models = run_strategy(strategy, data, ARCH, TrainConfig(epochs=2, augment_shift_px=0), progress=False)
    assert set(models) == {"index", "ring"}
    a, b = models["index"], models["ring"]
    shared = strategy in ("aggregate", "progressive")
    assert (a.state is b.state) == shared
    assert (a.finger is None) == shared
    if strategy == "progressive":
        assert a.stages == ["index", "ring"]
        assert [h["stage"] for h in a.history] == ["index"] * 2 + ["ring"] * 2
    if strategy == "transfer":
        assert a.stages == ["index+ring", "index"]
        assert [h["stage"] for h in a.history][:2] == ["aggregate", "aggregate"]
        assert a.seconds > 0  # the aggregate stage is counted in each sensor's time
        assert not torch.equal(a.state["head.output.bias"], b.state["head.output.bias"])


@pytest.mark.slow
def test_farm_train_then_eval_end_to_end(two_sensors, tmp_path):
    import subprocess

    from tests.helpers import PYTHON, REPO

    out = subprocess.run([PYTHON, "-m", "control_pc.cli", "--log-level", "WARNING", "train",
                          "--strategy", "individual", "--data", str(two_sensors), "--sensors", "index",
                          "--epochs", "1", "--filters", "4,4,4", "--dense", "16", "--size", "64,36",
                          "--out", str(tmp_path / "w")],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    weights = tmp_path / "w" / "individual" / "index" / "model.pt"
    assert weights.exists() and (tmp_path / "w" / "individual" / "index" / "model.pt.json").exists()
    # the default split: the last 20 % of train/ in collection order is the late validation set
    assert "51 training frames; validation: random 64, late 13" in out.stdout
    assert "images/s" in out.stdout
    import json

    training = json.loads((weights.parent / "model.pt.json").read_text())["metadata"]["training"]
    assert training["validation"]["selected_on"] == "late"
    assert set(training["validation"]["mae"]) == {"random", "late"}
    assert {"random_loss", "train_images_per_s"} <= set(training["history"][0])
    ev = subprocess.run([PYTHON, "-m", "control_pc.cli", "eval", "--weights", str(weights), "--data",
                         str(two_sensors / "index" / "val"), "--out", str(tmp_path / "o")],
                        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert ev.returncode == 0, ev.stderr
    assert "z_mm" in ev.stdout and "fz_n" in ev.stdout
    assert list((tmp_path / "o" / "eval").glob("*/scatter.png"))
    ev = subprocess.run([PYTHON, "-m", "control_pc.cli", "eval", "--weights", str(weights), "--data",
                         str(two_sensors / "index"), "--out", str(tmp_path / "o")],
                        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert ev.returncode == 0, ev.stderr  # a sensor folder: the same two validation sets as training
    summary = json.loads(sorted((tmp_path / "o" / "eval").glob("*/summary.json"))[-1].read_text())
    assert {k: v["n"] for k, v in summary["sets"].items()} == {"val": 64, "random": 64, "late": 13}


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_farm_compare_reduced_runs_all_four_strategies(two_sensors, tmp_path):
    """The reduced comparison: two sensors, tiny data, one epoch (the full one is `farm compare`)."""
    import json
    import shutil
    import subprocess

    from tests.helpers import PYTHON, REPO

    for finger in ("index", "ring"):  # a test set per sensor, as `farm datasets` writes
        shutil.copytree(two_sensors / finger / "val", tmp_path / "data" / finger / "test")
        for part in ("train", "val"):
            shutil.copytree(two_sensors / finger / part, tmp_path / "data" / finger / part)
    out = subprocess.run([PYTHON, "-m", "control_pc.cli", "--log-level", "WARNING", "compare",
                          "--data", str(tmp_path / "data"), "--sensors", "index,ring", "--epochs", "1",
                          "--filters", "4,4,4", "--dense", "16", "--size", "64,36",
                          "--out", str(tmp_path / "o"), "--save-weights", str(tmp_path / "w")],
                         capture_output=True, text=True, timeout=240, cwd=REPO)
    assert out.returncode == 0, out.stderr
    folder = next((tmp_path / "o" / "compare").iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert set(summary["mean_mae"]) == {"individual", "aggregate", "progressive", "transfer"}
    assert set(summary["improvement_over_individual_pct"]) == {"aggregate", "progressive", "transfer"}
    for per_sensor in summary["per_sensor_mae"].values():
        assert set(per_sensor) == {"index", "ring"}
        for mae in per_sensor.values():
            assert set(mae) == {"z_mm", "alpha_deg", "beta_deg", "fx_n", "fy_n", "fz_n"}
            assert all(v >= 0 for v in mae.values())
    tables = (folder / "tables.md").read_text()
    assert "paper, standard transfer" in tables and "per sensor" in tables
    assert (tmp_path / "w" / "ring" / "model.pt").exists()
    assert (tmp_path / "w" / "ring" / "model.onnx").exists()
