"""The sensor node runtime: frame sources, processing, model inference, the sensor, the Pyro5 daemon.

It imports neither the simulation nor learning; torch only where a torch model is built or read
(``model.cnn``, ``model.torch_runtime``, the ``.pt`` file), so a node on an ONNX model runs without it."""
