"""The microTac fingertips: the node runtime (``node``), the simulation (``sim``), learning the
model (``learning``), what they share (``common``), and where the data is (``resources``)."""

FINGERS = ("thumb", "index", "middle", "ring", "little")

__version__ = "0.1.0"
