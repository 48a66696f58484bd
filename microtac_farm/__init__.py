"""The microTac fingertips: the node runtime (``node``), the simulation (``sim``), learning the
model (``learning``), and what they share (``common``)."""

FINGERS = ("thumb", "index", "middle", "ring", "little")

__version__ = "0.1.0"
