"""Images a client sends to a node's remote face (``process``, ``predict``), checked before use.

An image crosses the wire as ``{"data": bytes, "shape": [h, w] or [h, w, c], "dtype": "uint8"}``
(``microtac_farm.node.sensor.image_payload``). Every field is checked, and the byte count against the
shape, before a single pixel is touched: a wrong image is refused by name, never resized or guessed.

Example::

    >>> import numpy as np
    >>> img = decode_image({"data": bytes(6), "shape": [2, 3], "dtype": "uint8"}, "test")
    >>> img.shape
    (2, 3)
    >>> decode_image({"data": bytes(5), "shape": [2, 3], "dtype": "uint8"}, "predict")
    Traceback (most recent call last):
    ...
    microtac_farm.common.errors.ImageFormatError: predict: 5 bytes of data for a uint8 image ...
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from microtac_farm.common.errors import ImageFormatError

#: a camera frame is at most this large (4K with three channels): bounds what one call may cost
MAX_SIDE_PX = 4096
DTYPES = ("uint8",)


def _data_bytes(data, where: str) -> bytes:
    if isinstance(data, dict) and data.get("encoding") == "base64":  # serpent's form of bytes
        import serpent

        try:
            return serpent.tobytes(data)
        except (TypeError, ValueError) as exc:
            raise ImageFormatError(f"{where}: image data is not valid base64 ({exc})") from None
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    raise ImageFormatError(f"{where}: image data must be bytes, got {type(data).__name__}")


def decode_image(payload, where: str, shape: Optional[tuple] = None) -> np.ndarray:
    """The image of a wire ``payload``; ``ImageFormatError`` naming ``where`` and what is wrong.

    ``shape``, when given, is the only shape accepted (e.g. the model's input)."""
    if not isinstance(payload, dict):
        raise ImageFormatError(f"{where}: an image is a dict with data, shape and dtype, got"
                               f" {type(payload).__name__}")
    missing = [k for k in ("data", "shape", "dtype") if k not in payload]
    if missing:
        raise ImageFormatError(f"{where}: image payload lacks {missing}")
    dtype, dims = payload["dtype"], payload["shape"]
    if dtype not in DTYPES:
        raise ImageFormatError(f"{where}: image dtype {str(dtype)[:20]!r} is not one of {DTYPES}")
    if (not isinstance(dims, (list, tuple)) or len(dims) not in (2, 3)
            or not all(isinstance(d, int) and not isinstance(d, bool) for d in dims)):
        raise ImageFormatError(f"{where}: image shape must be [height, width] or [height, width, channels]"
                               f" of ints, got {str(dims)[:60]}")
    dims = [int(d) for d in dims]
    if not all(1 <= d <= MAX_SIDE_PX for d in dims[:2]) or (len(dims) == 3 and dims[2] not in (1, 3)):
        raise ImageFormatError(f"{where}: image shape {dims} is out of range (sides 1-{MAX_SIDE_PX} px,"
                               " 1 or 3 channels)")
    if shape is not None and tuple(dims) != tuple(shape):
        raise ImageFormatError(f"{where}: image shape {dims} is not the {list(shape)} this node expects")
    data = _data_bytes(payload["data"], where)
    expected = int(np.prod(dims)) * np.dtype(dtype).itemsize
    if len(data) != expected:
        raise ImageFormatError(f"{where}: {len(data)} bytes of data for a {dtype} image of shape {dims}"
                               f" ({expected} expected)")
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(dims)
