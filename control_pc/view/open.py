"""``farm view RUN_FOLDER``: open a run's ``view.rrd`` in the Rerun viewer (native, or the web viewer)."""

from __future__ import annotations

import os
import signal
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
    cmd = [_rerun_binary(), str(path)]
    if web:
        cmd += ["--serve-web", "--web-viewer-port", str(int(web_port)), "--bind", "127.0.0.1",
                "--port", str(int(grpc_port))]
    return cmd


def _rerun_binary() -> str:
    """The viewer binary the SDK ships (what ``python -m rerun`` runs, as its own child): started
    directly, it is this process's child, and stops when this process does."""
    import rerun_cli

    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    base = Path(rerun_cli.__file__).parent
    bundled = base / "Rerun.app" / "Contents" / "MacOS" / "Rerun"
    path = bundled if sys.platform == "darwin" and bundled.exists() else base / "rerun"
    if sys.platform.startswith("win"):
        path = path.with_suffix(".exe")
    if not path.exists():
        raise ConfigError(f"farm view: the Rerun viewer is not at {path} (reinstall rerun-sdk)")
    return str(path)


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
    from control_pc.launcher import _child_setup

    parent = os.getpid()
    before = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM stops the viewer as Ctrl-C does
    viewer = subprocess.Popen(cmd, preexec_fn=(lambda: _child_setup(parent)) if os.name == "posix" else None)
    try:
        return viewer.wait()
    except KeyboardInterrupt:
        return 130
    finally:
        signal.signal(signal.SIGTERM, before)
        if viewer.poll() is None:
            viewer.terminate()
            try:
                viewer.wait(5)
            except subprocess.TimeoutExpired:
                viewer.kill()
                viewer.wait(5)


def _interrupt(signum, _frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)
