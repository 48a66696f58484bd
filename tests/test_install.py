"""An installed package runs: what docker/Dockerfile does (copy the source, ``pip install`` it, not
editable, remove the source), in a fresh venv, then ``farm run exp1`` from an empty folder."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import REPO

DOCKERFILE = REPO / "docker" / "Dockerfile"


def dockerfile_install() -> tuple[list, str]:
    """The Dockerfile's ``COPY`` steps as (repository path, image path) and the folder its ``RUN pip
    install`` installs; fails if that install is editable or leaves the source in the image."""
    copies, target = [], None
    for line in DOCKERFILE.read_text().replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if words[:1] == ["COPY"]:
            *sources, dest = words[1:]
            assert not any(s.startswith("--") for s in sources), line  # no --from/--chown here
            if dest.endswith("/"):
                copies += [(s, dest + Path(s).name) for s in sources]
            else:
                assert len(sources) == 1, line
                copies.append((sources[0], dest))
        elif words[:1] == ["RUN"] and "install" in words and words[words.index("install") - 1] == "pip":
            rest = words[words.index("install") + 1:]
            assert not {"-e", "--editable"} & set(rest), f"an editable install: {line}"
            given = [w for w in rest if not w.startswith("-")]
            if any(w.startswith("/") for w in given):
                target = given[0].rstrip(";&").split("[")[0]  # the folder, without its [extras]
                assert f"rm -rf {target}" in line, f"the image keeps the source {target}: {line}"
    assert target is not None, "docker/Dockerfile installs no copied source with pip"
    assert all(dest.startswith(target + "/") for _, dest in copies), copies
    return copies, target


def dockerfile_extras() -> str:
    """The extras the image installs by default (``ARG EXTRAS=...``)."""
    for line in DOCKERFILE.read_text().splitlines():
        if line.startswith("ARG EXTRAS="):
            return line.split("=", 1)[1].strip()
    return ""


def _files(folder: Path) -> set:
    return {p.relative_to(folder) for p in folder.rglob("*") if p.is_file()}


def test_the_dockerfile_copies_what_the_package_is_built_from():
    copies, _ = dockerfile_install()
    copied = {src for src, _ in copies}
    setup = (REPO / "setup.py").read_text()
    for folder in ("configs", "weights", "recordings"):  # the package data
        assert folder in copied and f'"{folder}"' in setup, folder
    assert {"pyproject.toml", "setup.py", "microtac_farm", "control_pc"} <= copied
    assert all((REPO / src).exists() for src in copied)


@pytest.mark.slow
@pytest.mark.timeout(1800)  # a fresh venv: torch and every dependency installed (6 min seen here)
def test_the_installed_package_runs_exp1_from_an_empty_folder(tmp_path):
    import shutil

    copies, target = dockerfile_install()
    source = tmp_path / "source"  # the image's build folder, here
    for src, dest in copies:
        into = source / Path(dest).relative_to(target)
        if (REPO / src).is_dir():
            shutil.copytree(REPO / src, into, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            into.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / src, into)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "MICROTAC_FARM_DATA", "PYTHONHOME")}
    env.update(MICROTAC_CACHE=str(tmp_path / "cache"), PYTHONUNBUFFERED="1")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, env=env, timeout=300)
    python, farm = venv / "bin" / "python", venv / "bin" / "farm"
    import torch

    # the torch step of the image: TORCH_SPEC, else the build the tests run on (a plain `torch` would
    # take a CUDA build of several GB)
    torch_spec = os.environ.get("TORCH_SPEC") or f"torch=={torch.__version__.split('+')[0]}"
    extras = dockerfile_extras()  # the control PC's image: the base install is a sensor node's
    for what in (torch_spec, f"{source}[{extras}]" if extras else str(source)):
        done = subprocess.run([str(python), "-m", "pip", "install", "-q", what], env=env, cwd=tmp_path,
                              capture_output=True, text=True, timeout=1200)
        assert done.returncode == 0, f"pip install {what}: {done.stderr[-3000:]}"
    shutil.rmtree(source)  # as the image does: nothing of the checkout is left to use

    work = tmp_path / "work"  # an empty working folder
    work.mkdir()
    where = subprocess.run([str(python), "-c", "import sys, microtac_farm, control_pc; "
                            "print(microtac_farm.__file__); print(control_pc.__file__); print(*sys.path)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True, timeout=120)
    module_files, path = where.stdout.splitlines()[:2], where.stdout.splitlines()[2]
    assert all(Path(f).is_relative_to(venv) for f in module_files), module_files
    assert str(REPO) not in path  # the checkout is not on the installed package's sys.path
    root = subprocess.run([str(farm), "paths", "--root"], cwd=work, env=env, capture_output=True,
                          text=True, check=True, timeout=120).stdout.strip()
    data = Path(root)
    assert data.is_relative_to(venv) and data.name == "_data", root  # the package data
    data_files = _files(data)
    assert Path("configs/gains.yaml") in data_files and Path("weights/index/model.pt") in data_files

    run = subprocess.run([str(farm), "run", "exp1", "--rig", "lockstep", "--trials", "1", "--masses", "100",
                          "--inputs", "step", "--no-baselines"], cwd=work, env=env, capture_output=True,
                         text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert {p.name for p in work.iterdir()} == {"outputs"}  # everything it wrote is under ./outputs
    (folder,) = (work / "outputs" / "exp1").iterdir()
    assert {"config.json", "log.txt", "ticks.csv", "trials.jsonl", "summary.json", "summary.md"} <= {
        p.name for p in folder.iterdir()}
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["trials"] == 1 and summary["passed"] is True
    config = json.loads((folder / "config.json").read_text())
    assert config["data_root"] == root and config["rig"] == "lockstep"
    assert str(REPO) not in (folder / "config.json").read_text() + (folder / "log.txt").read_text()
    assert _files(data) == data_files  # nothing was written into the package data
