"""Named factories in configs (``"package.module:factory"``), imported with a clear error."""

from __future__ import annotations

import importlib
from typing import Callable

from microtac_farm.common.errors import ConfigError


def import_factory(spec: str, what: str) -> Callable:
    """The callable that ``spec`` names; ``ConfigError`` naming ``what`` and ``spec`` otherwise."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ConfigError(f"{what} {spec!r} must look like 'package.module:factory'")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"{what} {spec!r} cannot be imported: {exc}") from exc
