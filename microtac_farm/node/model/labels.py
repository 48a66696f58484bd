"""Label scaling between physical units and the network's [-1, 1] targets (pure numpy, no torch).

Each label has a range ``[low, high]`` (the pose and force ranges of the paper's training data,
Table "pose and shear parameter ranges"); ``low`` maps to -1, ``high`` to 1, linearly. Values
outside the range map outside [-1, 1]: nothing is clipped, so an out-of-range prediction stays
visible.

Example::

    import numpy as np
    from microtac_farm.node.model.labels import MICROTAC_LABELS, from_unit_range, to_unit_range
    to_unit_range(np.array([2.0, -20.0, 0.0, 0.0, 4.0, 12.0]), MICROTAC_LABELS)
    # array([ 0., -1.,  0.,  0.,  1.,  1.])
    from_unit_range(np.zeros(6), MICROTAC_LABELS)  # array([2., 0., 0., 0., 0., 6.])
    [output_key(s) for s in MICROTAC_LABELS]
    # ['z_mm', 'alpha_deg', 'beta_deg', 'fx_n', 'fy_n', 'fz_n']
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class LabelSpec:
    """One predicted quantity: a name, its unit and the range that scales to [-1, 1].

    >>> LabelSpec("fz", "n", 0.0, 12.0).span
    12.0
    """

    name: str
    unit: str
    low: float
    high: float

    def __post_init__(self) -> None:
        for key in ("name", "unit"):
            value = getattr(self, key)
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"label {key} must be a non-empty string, got {value!r}")
        for key in ("low", "high"):
            value = getattr(self, key)
            is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not is_number or not math.isfinite(value):
                raise ValueError(
                    f"label {self.name!r}: {key} must be a finite number, got {value!r}"
                )
            object.__setattr__(self, key, float(value))
        if not self.high > self.low:
            raise ValueError(
                f"label {self.name!r}: high {self.high} must be greater than low {self.low}"
            )

    @property
    def span(self) -> float:
        return self.high - self.low

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> LabelSpec:
        """Inverse of ``to_dict``; every key is required and unknown keys raise ValueError."""
        if not isinstance(raw, dict):
            raise ValueError(f"a label must be a mapping, got {type(raw).__name__} ({raw!r})")
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(raw) - set(known))
        missing = [k for k in known if k not in raw]
        if unknown or missing:
            raise ValueError(
                f"label {raw!r}: unknown key(s) {unknown}, missing key(s) {missing}; "
                f"a label has exactly {known}"
            )
        return cls(**raw)


def output_key(spec: LabelSpec) -> str:
    """The key of a label in a prediction dict: ``"<name>_<unit>"``, lower case.

    >>> output_key(LabelSpec("Fx", "N", -4, 4))
    'fx_n'
    """
    return f"{spec.name.strip().lower()}_{spec.unit.strip().lower()}"


def output_keys(specs: Sequence[LabelSpec]) -> tuple[str, ...]:
    """``output_key`` of every label; raises ValueError if two labels share a key.

    >>> output_keys(MICROTAC_LABELS)[:2]
    ('z_mm', 'alpha_deg')
    """
    keys = tuple(output_key(s) for s in specs)
    dupes = sorted({k for k in keys if keys.count(k) > 1})
    if dupes:
        raise ValueError(f"labels share the output key(s) {dupes}; give each label a distinct name")
    return keys


def _bounds(
    specs: Sequence[LabelSpec], values: np.ndarray, what: str
) -> tuple[np.ndarray, np.ndarray]:
    if values.ndim == 0 or values.shape[-1] != len(specs):
        raise ValueError(
            f"{what} of shape {values.shape} does not fit {len(specs)} labels "
            f"({', '.join(output_key(s) for s in specs)}); "
            f"the last axis must have {len(specs)} values"
        )
    low = np.array([s.low for s in specs], dtype=np.float64)
    high = np.array([s.high for s in specs], dtype=np.float64)
    return low, high


def to_unit_range(values: Any, specs: Sequence[LabelSpec]) -> np.ndarray:
    """Physical values (last axis = one per label) -> [-1, 1]: ``2 (v - low) / (high - low) - 1``.

    >>> to_unit_range([2.0, 12.0], [LabelSpec("z", "mm", 0, 4), LabelSpec("fz", "n", 0, 12)])
    array([0., 1.])
    """
    v = np.asarray(values, dtype=np.float64)
    low, high = _bounds(specs, v, "values")
    return 2.0 * (v - low) / (high - low) - 1.0


def from_unit_range(scaled: Any, specs: Sequence[LabelSpec]) -> np.ndarray:
    """Inverse of ``to_unit_range``: [-1, 1] -> physical units, ``low + (s + 1) (high - low) / 2``.

    >>> from_unit_range([[-1.0], [1.0]], [LabelSpec("alpha", "deg", -20, 20)])
    array([[-20.],
           [ 20.]])
    """
    s = np.asarray(scaled, dtype=np.float64)
    low, high = _bounds(specs, s, "scaled values")
    return low + (s + 1.0) * 0.5 * (high - low)


#: The paper's six outputs and their training ranges (Table "pose and shear parameter ranges").
MICROTAC_LABELS: tuple[LabelSpec, ...] = (
    LabelSpec("z", "mm", 0.0, 4.0),
    LabelSpec("alpha", "deg", -20.0, 20.0),
    LabelSpec("beta", "deg", -20.0, 20.0),
    LabelSpec("fx", "n", -4.0, 4.0),
    LabelSpec("fy", "n", -4.0, 4.0),
    LabelSpec("fz", "n", 0.0, 12.0),
)
