"""What crosses the wire: our typed errors are re-raised as themselves on the client.

Pyro5 only rebuilds builtin and Pyro5 exceptions; registering ours keeps "corrupt frame ..." a
``CorruptFrameError`` on the control PC instead of a ``SerializeError``. Import this module on both
ends (the daemon and the farm client do).
"""

from __future__ import annotations

import inspect

from Pyro5.serializers import SerializerBase

from microtac_farm.common import errors

SERIALIZERS = ("msgpack", "serpent", "marshal", "json")
DEFAULT_SERIALIZER = "msgpack"  # measured fastest for the control-loop call: benchmarks/bench_serializers.py


def _register_errors() -> None:
    for _name, cls in inspect.getmembers(errors, inspect.isclass):
        if issubclass(cls, errors.FarmError):
            classname = f"{cls.__module__}.{cls.__qualname__}"
            SerializerBase.register_dict_to_class(
                classname, lambda _n, data, _cls=cls: SerializerBase.make_exception(_cls, data))


_register_errors()
