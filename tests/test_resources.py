"""The data root (configs, weights, recordings): the checkout by default here, ``$MICROTAC_FARM_DATA``
when set, and command-line paths against the working folder before the data root."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from control_pc.cli import main
from control_pc.control.lockstep import sensor_configs
from control_pc.controllers import load_gains
from control_pc.experiments.config import load_experiment_config
from control_pc.experiments.runner import with_shipped_models
from microtac_farm import resources
from microtac_farm.common.errors import ConfigError
from tests.helpers import REPO


@pytest.fixture
def own_data(tmp_path, monkeypatch):
    """A data root of one's own: the checkout's configs (copied, to edit) and its weights and
    recordings (linked), named by $MICROTAC_FARM_DATA."""
    root = tmp_path / "data"
    shutil.copytree(REPO / "configs", root / "configs")
    for folder in ("weights", "recordings"):
        (root / folder).symlink_to(REPO / folder)
    monkeypatch.setenv(resources.ENV, str(root))
    return root


def test_the_checkout_is_the_data_root_when_nothing_else_is_set(monkeypatch):
    monkeypatch.delenv(resources.ENV, raising=False)
    assert resources.data_root() == REPO and resources.data_source() == "source checkout"
    assert resources.data_path("configs", "gains.yaml") == REPO / "configs" / "gains.yaml"


def test_the_environment_variable_names_another_data_root(own_data):
    assert resources.data_root() == own_data.resolve() and resources.data_source() == f"${resources.ENV}"
    gains = own_data / "configs" / "gains.yaml"
    text = gains.read_text()
    assert "kp: 110 " in text
    gains.write_text(text.replace("kp: 110 ", "kp: 123 ", 1))  # force feedback's K_P
    assert load_gains().force_feedback.pid.kp == 123.0  # the default gains come from there
    (own_data / "configs" / "experiments" / "exp1.yaml").write_text("trials: 7\n")
    assert load_experiment_config("exp1").trials == 7
    # a config's relative paths resolve against its own folder, so inside that data root
    live = sensor_configs(resources.data_path("configs", "sensors", "live"))
    assert live["index"].config_path.startswith(str(own_data.resolve()))
    shipped = with_shipped_models(live, "onnx")
    assert shipped["ring"].model.weights == str(own_data.resolve() / "weights" / "ring" / "model.pt")


def test_a_data_root_without_configs_is_refused_by_name(tmp_path, monkeypatch):
    monkeypatch.setenv(resources.ENV, str(tmp_path))
    with pytest.raises(ConfigError, match=r"MICROTAC_FARM_DATA.*no configs/ folder"):
        resources.data_root()
    with pytest.raises(ConfigError, match="MICROTAC_FARM_DATA"):
        load_gains()


def test_a_missing_experiment_config_is_an_error_not_the_defaults(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: cannot read it"):
        load_experiment_config("exp1", tmp_path / "nope.yaml")


def test_command_line_paths_take_the_working_folder_first(tmp_path, monkeypatch, own_data):
    work = tmp_path / "work"
    (work / "configs").mkdir(parents=True)
    monkeypatch.chdir(work)
    (work / "configs" / "gains.yaml").write_text("description: mine\n")
    assert resources.user_path("configs/gains.yaml") == Path("configs/gains.yaml")
    # not in the working folder: the data root's file of that name
    index = own_data.resolve() / "configs" / "sensors" / "index.yaml"
    assert resources.user_path("configs/sensors/index.yaml") == index
    # in neither: as given, so the reader's error names it
    assert resources.user_path("configs/nope.yaml") == Path("configs/nope.yaml")
    absolute = tmp_path / "elsewhere.yaml"
    assert resources.user_path(absolute) == absolute


def test_farm_paths_prints_the_data_root(capsys, own_data):
    assert main(["paths", "--root"]) == 0
    assert capsys.readouterr().out.strip() == str(own_data.resolve())
    assert main(["paths"]) == 0
    out = capsys.readouterr().out
    assert f"${resources.ENV}" in out and str(own_data.resolve() / "weights") in out
