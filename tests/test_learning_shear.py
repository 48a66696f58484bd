"""The blocked validation split, the gamma augmentation and the training losses (fast)."""

import numpy as np
import pytest
import torch

from microtac_farm.learning.datasets import blocked_split, load_dataset
from microtac_farm.learning.torch_data import TorchTactileDataset, random_gamma
from microtac_farm.learning.training import TrainConfig, evaluate_loss, loss_fn
from tests.test_learning import SMALL, make_tiny, write_lab_folder, z_of


def test_blocked_split_holds_out_stretches_spread_along_the_collection(tmp_path):
    numbers = np.random.default_rng(5).permutation(np.arange(1, 201))  # one collection of 200
    train = load_dataset(write_lab_folder(tmp_path / "train", numbers[:160]), image_params=SMALL)
    val = load_dataset(write_lab_folder(tmp_path / "val", numbers[160:]), image_params=SMALL)
    sp = blocked_split(train, val, 0.2, n_blocks=10)
    assert sp.one_numbering and len(sp.train) == 128  # 8 of the 10 blocks of 16 training frames
    order = np.sort(train.collected)
    held_train = set(order[32:48]) | set(order[112:128])  # blocks 2 and 7
    assert {n for n in sp.late.collected if f"image_{int(n)}.png" in train.names} == held_train
    # the held stretches sample both halves of the collection, not its end alone
    assert sp.late.collected.min() < np.median(order) < sp.late.collected.max()
    assert sp.cut == order[32]
    stretches = [(order[32], order[48]), (order[112], order[128])]
    for n in val.collected:  # a validation frame is held exactly when it lies in a held stretch
        held = any(lo <= n < hi for lo, hi in stretches)
        assert (f"image_{int(n)}.png" in sp.late.names) == held
    parts = [set(sp.train.names), set(sp.random.names), set(sp.late.names)]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    assert set.union(*parts) == {f"image_{n}.png" for n in numbers}
    for part in (sp.train, sp.random, sp.late):
        assert np.allclose(part.targets[:, 0], z_of(part.collected))
    for lo, hi in stretches:  # no training frame lies inside a held stretch
        assert not ((sp.train.collected >= lo) & (sp.train.collected < hi)).any()


def test_blocked_split_names_what_is_wrong(tmp_path):
    train = load_dataset(write_lab_folder(tmp_path / "t", list(range(1, 9))), image_params=SMALL)
    val = load_dataset(write_lab_folder(tmp_path / "v", [20]), image_params=SMALL)
    with pytest.raises(ValueError, match="fraction"):
        blocked_split(train, val, 1.0)
    with pytest.raises(ValueError, match="n_blocks"):
        blocked_split(train, val, 0.2, n_blocks=4)
    with pytest.raises(ValueError, match="too few"):
        blocked_split(train, val, 0.2, n_blocks=10)


def test_random_gamma_moves_edge_pixels_and_keeps_black_and_white():
    image = np.array([[0, 64, 128, 191, 255]], np.uint8)
    rng = np.random.default_rng(0)
    draws = [random_gamma(image, 0.5, rng) for _ in range(200)]
    assert all(d[0, 0] == 0 and d[0, 4] == pytest.approx(255) for d in draws)
    mids = np.array([d[0, 2] for d in draws])
    # gammas log-uniform in [exp(-0.5), exp(0.5)]: 128 goes to 255 * 0.502 ** gamma
    lo, hi = 255 * 0.502 ** np.exp(0.5), 255 * 0.502 ** np.exp(-0.5)
    assert lo - 1e-3 <= mids.min() < 110 and 150 < mids.max() <= hi + 1e-3
    assert np.all(np.diff([d[0, 1:4] for d in draws], axis=1) > 0)  # order kept: a monotone map
    assert random_gamma(image, 0.0, rng) is image
    ds = TorchTactileDataset(np.repeat(image[None], 2, 0), np.zeros((2, 5)), augment_gamma=0.5, seed=1)
    assert not np.allclose(ds[0][0].numpy(), ds[0][0].numpy())  # drawn anew on every read
    with pytest.raises(ValueError, match="augment_gamma"):
        TorchTactileDataset(image[None], np.zeros((1, 5)), augment_gamma=-0.1)


def test_losses_are_what_they_say_and_bad_ones_are_named():
    out, y = torch.tensor([[0.0, 0.5]]), torch.tensor([[0.3, -0.5]])
    assert float(loss_fn("mse")(out, y)) == pytest.approx((0.09 + 1.0) / 2)
    assert float(loss_fn("l1")(out, y)) == pytest.approx((0.3 + 1.0) / 2)
    # huber: quadratic below delta, linear above it
    assert float(loss_fn("huber", 0.5)(out, y)) == pytest.approx((0.5 * 0.09 + 0.5 * (1.0 - 0.25)) / 2)
    with pytest.raises(ValueError, match="loss must be one of"):
        TrainConfig(loss="mae")
    with pytest.raises(ValueError, match="huber_delta"):
        TrainConfig(loss="huber", huber_delta=0.0)
    with pytest.raises(ValueError, match="augment_gamma"):
        TrainConfig(augment_gamma=-1.0)


def test_validation_loss_is_measured_in_the_training_loss(tmp_path):
    from microtac_farm.node.model.cnn import CNNArchitecture, PoseForceCNN

    ds = load_dataset(write_lab_folder(tmp_path / "d", list(range(10, 30))), image_params=SMALL)
    torch.manual_seed(0)
    net = PoseForceCNN(CNNArchitecture(conv_filters=(4, 4), dense_units=(8,), input_shape=(36, 64)))
    with torch.inference_mode():
        out = net.eval()(torch.from_numpy(ds.images[:, None].astype(np.float32) / 255))
    y = torch.from_numpy(ds.scaled_targets())
    for name in ("mse", "l1"):
        assert evaluate_loss(net, ds, torch.device("cpu"), loss=name) == pytest.approx(
            float(loss_fn(name)(out, y)), rel=1e-5)


@pytest.mark.slow
def test_farm_train_holds_out_blocks_with_the_loss_and_gamma_asked_for(two_sensors, tmp_path):
    import json
    import subprocess

    from tests.helpers import PYTHON, REPO

    base = [PYTHON, "-m", "control_pc.cli", "--log-level", "WARNING", "train", "--strategy", "individual",
            "--data", str(two_sensors), "--sensors", "index", "--epochs", "1", "--filters", "4,4,4",
            "--dense", "16", "--size", "64,36", "--out", str(tmp_path / "w")]
    out = subprocess.run(base + ["--held-out", "blocked", "--loss", "l1", "--gamma", "0.3"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    # 64 training frames in 10 blocks: blocks 2 and 7 (6 frames each) are held out
    assert "52 training frames; validation: random 64, late 12 (blocked" in out.stdout
    meta = json.loads((tmp_path / "w" / "individual" / "index" / "model.pt.json").read_text())["metadata"]
    assert meta["training"]["config"]["loss"] == "l1" and meta["training"]["config"]["augment_gamma"] == 0.3
    assert meta["training"]["validation"]["held_out"] == "blocked"
    bad = subprocess.run(base + ["--gamma", "-1"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert bad.returncode != 0 and "augment_gamma" in bad.stdout + bad.stderr


@pytest.fixture(scope="module")
def two_sensors(tmp_path_factory):
    root = tmp_path_factory.mktemp("two")
    for j, part in enumerate(("train", "val")):
        make_tiny(root / "index" / part, seed=j)
    return root
