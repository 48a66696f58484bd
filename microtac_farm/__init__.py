"""Code that runs on a microTac sensor node: frame sources, image processing, model, sensor, daemon."""

FINGERS = ("thumb", "index", "middle", "ring", "little")

__version__ = "0.1.0"
