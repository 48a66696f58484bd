"""Where the farm finds its data: the configs, the shipped weights and the committed recordings.

The data root is a folder holding ``configs/``, ``weights/`` and ``recordings/``. It is the first of:

1. ``$MICROTAC_FARM_DATA``, if set (a folder of your own with that layout);
2. the package data installed with the package (``microtac_farm/_data/``, built into the wheel from
   the repository's top-level ``configs/``, ``weights/`` and ``recordings/``);
3. the source checkout this module lives in (an editable install or ``PYTHONPATH``).

Relative paths inside a config file resolve against that file's folder, so inside the data root.
A path given on the command line resolves against the working folder; a relative one that is not
there but is in the data root (``configs/sensors/index.yaml``) is taken from the data root. Outputs
go under the working folder (``./outputs``).

Example::

    from microtac_farm import resources
    resources.data_path("configs", "gains.yaml")    # .../configs/gains.yaml of the data root
    resources.user_path("configs/sensors/index.yaml")  # ./configs/... if present, else the data root's
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Union

from microtac_farm.common.errors import ConfigError

log = logging.getLogger(__name__)

ENV = "MICROTAC_FARM_DATA"
PACKAGED = Path(__file__).resolve().parent / "_data"
CHECKOUT = Path(__file__).resolve().parents[1]
FOLDERS = ("configs", "weights", "recordings")


def _has_layout(folder: Path) -> bool:
    return (folder / "configs").is_dir()


def data_root() -> Path:
    """The data root (see the module's doc); ``ConfigError`` naming each place tried if none has it."""
    return _find()[0]


def data_source() -> str:
    """How the data root was chosen: ``$MICROTAC_FARM_DATA``, ``package data`` or ``source checkout``."""
    return _find()[1]


def _find() -> tuple[Path, str]:
    env = os.environ.get(ENV)
    if env:
        root = Path(os.path.expanduser(env)).resolve()
        if not _has_layout(root):
            raise ConfigError(f"${ENV} is {env!r}, but {root} holds no configs/ folder; point it at a folder "
                              f"with {', '.join(f + '/' for f in FOLDERS)} (or unset it)")
        return root, f"${ENV}"
    if _has_layout(PACKAGED):
        return PACKAGED, "package data"
    if _has_layout(CHECKOUT):
        return CHECKOUT, "source checkout"
    raise ConfigError(f"no data folder: ${ENV} is not set, there is no package data at {PACKAGED} and no "
                      f"source checkout at {CHECKOUT}; reinstall the package (`pip install .` from the "
                      f"repository) or set ${ENV} to a folder holding configs/, weights/ and recordings/")


def data_path(*parts: str) -> Path:
    """A path under the data root, e.g. ``data_path("weights", "index", "model.pt")``."""
    return data_root().joinpath(*parts)


def user_path(path: Union[str, os.PathLike]) -> Path:
    """A path given on the command line: absolute as given; relative against the working folder, or,
    if it is not there, the data root's file of that name when it has one."""
    given = Path(os.path.expanduser(os.fspath(path)))
    if given.is_absolute() or given.exists():
        return given
    try:
        shipped = data_root() / given
    except ConfigError:  # no data root: the caller's own error names the path as given
        return given
    if shipped.exists():
        log.debug("%s: not in the working folder, using %s (%s)", given, shipped, data_source())
        return shipped
    return given
