"""Frame sources behind one interface (``FrameSource``): camera, replay, simulated."""

from microtac_farm.node.sources.base import Frame, FrameSource


def build_source(name: str, cfg) -> FrameSource:
    """Build the backend a ``SourceConfig`` names; heavy or optional backends import lazily."""
    if cfg.type == "replay":
        from microtac_farm.node.sources.replay import ReplaySource

        return ReplaySource.from_config(name, cfg)
    if cfg.type == "camera":
        from microtac_farm.node.sources.camera import CameraSource

        return CameraSource.from_config(name, cfg)
    if cfg.type == "simulated":
        from microtac_farm.node.sources.simulated import SimulatedSource

        return SimulatedSource.from_config(name, cfg)
    raise ValueError(f"unknown source type {cfg.type!r}")


__all__ = ["Frame", "FrameSource", "build_source"]
