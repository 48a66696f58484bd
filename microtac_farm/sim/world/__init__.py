"""The simulated world: physics, its plain-type API, the Pyro5 service and the fingertips' contact feed."""
