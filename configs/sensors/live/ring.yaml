# Sensor node of the ring fingertip on the simulated world: the microTac twin renders, live, the
# contact the world service solves for this fingertip (frames are simulated, not a real sensor).
# Start the world first (`farm world`); the node finds it through the name server.
finger: ring
description: "live twin frames of the simulated world's contact"
source:
  type: simulated
  rate_hz: 60
  world: {ns_host: 127.0.0.1, ns_port: 9090}   # the world service, found through this name server
processing:
  gray: true
  bbox: null
  size: [160, 90]         # as the shipped models (weights/<finger>/model.pt.json)
  interpolation: area
  threshold: null
  circle_mask_radius: null
reference: null           # taken at start from the first (out of contact) frame
model:
  weights: ../../../weights/ring/model.pt   # standard transfer (docs/models/README.md)
  runtime: onnx           # runs the model.onnx exported beside it (no torch); torch gives the same to 1e-4
node:
  host: 127.0.0.1
  port: 9104
  object_id: microtac.sensor.ring
  name_server:
    host: 127.0.0.1
    port: 9090
