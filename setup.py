"""Packaging beyond ``pyproject.toml``: the repository's top-level ``configs/``, ``weights/`` and
``recordings/`` ship inside the wheel as package data, under ``microtac_farm/_data/``, where
``microtac_farm.resources`` finds them (the folders themselves stay where they are)."""

from setuptools import find_namespace_packages, setup

DATA = {
    "configs": ["**/*.yaml"],
    "weights": ["README.md", "**/*.pt", "**/*.pt.json", "**/*.onnx", "**/*.onnx.json"],
    "recordings": ["**/*.json", "**/*.csv", "**/*.png"],
}

CODE = find_namespace_packages(include=["microtac_farm*", "control_pc*"], exclude=["microtac_farm._data*"])

setup(
    packages=CODE + [f"microtac_farm._data.{folder}" for folder in DATA],
    package_dir={f"microtac_farm._data.{folder}": folder for folder in DATA},
    package_data={f"microtac_farm._data.{folder}": patterns for folder, patterns in DATA.items()},
    include_package_data=False,  # only the patterns above, whatever else lies in the folders
)
