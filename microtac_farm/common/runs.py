"""The folder every run writes: ``<out>/<command>/<timestamp>/`` (config, log, data, summary, plots)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Union


def run_folder(out_root: Union[str, Path], command: str) -> Path:
    """Create and return ``out_root/command/YYYYmmdd-HHMMSS`` (with ``-2``, ``-3``... if taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(out_root) / command
    folder, n = base / stamp, 1
    while folder.exists():
        n += 1
        folder = base / f"{stamp}-{n}"
    folder.mkdir(parents=True)
    return folder
