"""The control loop: readings in, controller, commands out, at the camera rate."""
