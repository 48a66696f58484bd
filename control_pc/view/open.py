"""``farm view RUN_FOLDER``: open a run's ``view.rrd`` in the Rerun viewer (native, or the web viewer)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from control_pc.view.live import RECORDING
from microtac_farm.errors import ConfigError


def recording_path(target: str) -> Path:
    path = Path(target)
    if path.is_dir():
        path = path / RECORDING
    if not path.is_file():
        hint = (" (the run was made without --view: `farm run ... --view` keeps one)"
                if path.parent.is_dir() else "")
        raise ConfigError(f"farm view {target}: no recording at {path}{hint}")
    return path


def viewer_command(path: Path, web: bool = False, web_port: int = 9090) -> list:
    try:
        import rerun  # noqa: F401 - the viewer ships with the SDK
    except ImportError as exc:
        raise ConfigError("farm view needs rerun-sdk, the optional extra `.[view]`:"
                          " pip install -e '.[view]' (or pip install rerun-sdk)") from exc
    cmd = [sys.executable, "-m", "rerun", str(path)]
    if web:
        cmd += ["--serve-web", "--web-viewer-port", str(int(web_port)), "--bind", "127.0.0.1"]
    return cmd


def open_recording(target: str, web: bool = False, web_port: int = 9090) -> int:
    path = recording_path(target)
    cmd = viewer_command(path, web, web_port)
    if web:
        print(f"view: {path} at http://127.0.0.1:{web_port} (Ctrl-C to stop)")
    try:
        return subprocess.call(cmd)
    except KeyboardInterrupt:
        return 130
