"""The sensor node runtime: frame sources, processing, model inference, the sensor, the Pyro5 daemon.

Importing it needs neither torch (only the torch runtime of ``model`` loads it) nor the simulation."""
