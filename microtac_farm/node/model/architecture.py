"""The CNN's hyperparameters and the shapes they fix, without PyTorch (a sensor node reads them).

``CNNArchitecture`` is what a weights file records; ``feature_shapes``, ``flattened_size`` and
``parameter_count`` compute the network's sizes from it. The network itself is
``microtac_farm.node.model.cnn.PoseForceCNN`` (PyTorch).

>>> flattened_size(CNNArchitecture()), parameter_count(CNNArchitecture())
(2496, 1572518)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

POOL = 2  # max-pooling window and stride of every conv block


@dataclass(frozen=True)
class CNNArchitecture:
    """Hyperparameters that fix the network's shape (everything a state dict needs to load).

    Sequences are stored as tuples; lists are accepted and converted.

    >>> CNNArchitecture(conv_filters=[16, 16]).conv_filters
    (16, 16)
    """

    conv_filters: tuple[int, ...] = (32, 32, 32, 32)
    kernel_size: int = 3
    dense_units: tuple[int, ...] = (512, 512)
    dropout: float = 0.0
    input_shape: tuple[int, int] = (135, 240)  # (height, width) in pixels
    n_outputs: int = 6
    members: int = 1  # more than one: an ensemble of that many such nets, their outputs averaged

    def __post_init__(self) -> None:
        for name in ("conv_filters", "dense_units", "input_shape"):
            value = getattr(self, name)
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"{name} must be a list of integers, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        if not self.conv_filters:
            raise ValueError("conv_filters must name at least one conv layer")
        _check_ints("conv_filters", self.conv_filters)
        _check_ints("dense_units", self.dense_units)
        _check_ints("input_shape", self.input_shape)
        if len(self.input_shape) != 2:
            raise ValueError(f"input_shape {list(self.input_shape)} must be [height, width]")
        _check_ints("kernel_size", (self.kernel_size,))
        _check_ints("n_outputs", (self.n_outputs,))
        _check_ints("members", (self.members,))
        if isinstance(self.dropout, bool) or not isinstance(self.dropout, (int, float)):
            raise ValueError(f"dropout must be a number in [0, 1), got {self.dropout!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout {self.dropout} must be in [0, 1)")
        object.__setattr__(self, "dropout", float(self.dropout))
        c, h, w = feature_shapes(self)[-1]
        if h < 1 or w < 1:
            raise ValueError(
                f"input_shape {list(self.input_shape)} is too small for {len(self.conv_filters)} "
                f"conv blocks of kernel {self.kernel_size} (the feature map shrinks to {h}x{w}); "
                "use a larger image or fewer conv_filters"
            )

    @property
    def total_kernels(self) -> int:
        """Number of convolutional kernels over all layers (the paper's "480")."""
        return sum(self.conv_filters)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-ready dict (tuples become lists)."""
        raw = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in raw.items()}

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> CNNArchitecture:
        """Inverse of ``to_dict``. Missing keys take their defaults; unknown keys raise ValueError.

        >>> CNNArchitecture.from_dict(CNNArchitecture().to_dict()) == CNNArchitecture()
        True
        """
        if not isinstance(raw, dict):
            raise ValueError(f"architecture must be a mapping, got {type(raw).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(
                f"architecture: unknown key(s) {unknown}; known keys are {sorted(known)}"
            )
        return cls(**raw)


def _check_ints(name: str, values: tuple) -> None:
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must hold positive integers, got {v!r}")


def feature_shapes(arch: CNNArchitecture) -> list[tuple[int, int, int]]:
    """``(channels, height, width)`` after each conv block, computed without running the net.

    A 3x3 conv without padding takes 2 pixels off each side length; the 2x2 max pool then halves
    it, rounding down.

    >>> feature_shapes(CNNArchitecture())
    [(32, 66, 119), (32, 32, 58), (32, 15, 28), (32, 6, 13)]
    """
    h, w = arch.input_shape
    shapes = []
    for filters in arch.conv_filters:
        h = (h - arch.kernel_size + 1) // POOL
        w = (w - arch.kernel_size + 1) // POOL
        shapes.append((filters, h, w))
    return shapes


def flattened_size(arch: CNNArchitecture) -> int:
    """Length of the flattened last feature map, the first dense layer's input size.

    >>> flattened_size(CNNArchitecture()), flattened_size(PAPER_480)
    (2496, 9360)
    """
    c, h, w = feature_shapes(arch)[-1]
    return c * h * w


def parameter_count(arch: CNNArchitecture) -> int:
    """Number of trainable parameters (of all members), computed without building the net.

    >>> parameter_count(CNNArchitecture()), parameter_count(CNNArchitecture(members=2))
    (1572518, 3145036)
    """
    k2 = arch.kernel_size**2
    total, c_in = 0, 1
    for c_out in arch.conv_filters:
        total += c_out * c_in * k2 + c_out  # conv weight + bias
        total += 2 * c_out  # batch-norm weight + bias
        c_in = c_out
    n_in = flattened_size(arch)
    for units in (*arch.dense_units, arch.n_outputs):
        total += n_in * units + units
        n_in = units
    return total * arch.members


#: The default: 32 filters in each of the 4 conv layers.
DEFAULT = CNNArchitecture()
#: One reading of the paper's "480 convolutional kernels": 120 in each of the 4 conv layers.
PAPER_480 = CNNArchitecture(conv_filters=(120, 120, 120, 120))
