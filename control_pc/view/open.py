"""``farm view RUN_FOLDER``: open a run's ``view.rrd`` in the Rerun viewer (native, or the web viewer)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from control_pc.view.live import RECORDING
from microtac_farm.common.errors import ConfigError


def recording_path(target: str) -> Path:
    path = Path(target)
    if path.is_dir():
        path = path / RECORDING
    if not path.is_file():
        hint = (" (the run was made without --view: `farm run ... --view` keeps one)"
                if path.parent.is_dir() else "")
        raise ConfigError(f"farm view {target}: no recording at {path}{hint}")
    return path


def viewer_command(path: Path, web: bool = False, web_port: int = 9090, grpc_port: int = 0) -> list:
    """The Rerun CLI on ``path``; with ``web``, its web viewer on 127.0.0.1:``web_port`` and the
    recording served over gRPC on ``grpc_port`` (0: a free one)."""
    try:
        import rerun  # noqa: F401 - the viewer ships with the SDK
    except ImportError as exc:
        raise ConfigError("farm view needs rerun-sdk, the optional extra `.[view]`:"
                          " pip install -e '.[view]' (or pip install rerun-sdk)") from exc
    cmd = [sys.executable, "-m", "rerun", str(path)]
    if web:
        cmd += ["--serve-web", "--web-viewer-port", str(int(web_port)), "--bind", "127.0.0.1",
                "--port", str(int(grpc_port))]
    return cmd


def web_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's page, connected to the recording's gRPC server."""
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"


def open_recording(target: str, web: bool = False, web_port: int = 9090, grpc_port: int = 0) -> int:
    path = recording_path(target)
    if web and not grpc_port:
        from control_pc.launcher import free_port

        grpc_port = free_port()
    cmd = viewer_command(path, web, web_port, grpc_port)
    if web:
        print(f"view: {path} at {web_url(web_port, grpc_port)} (Ctrl-C to stop)", flush=True)
    try:
        return subprocess.call(cmd)
    except KeyboardInterrupt:
        return 130
