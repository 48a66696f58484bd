# Sensor node of the thumb fingertip.
# It replays the microTac digital twin's committed recording of this fingertip (simulated frames,
# not a real sensor; regenerate with `farm twin-record --out recordings`)
# and runs the shipped model of this fingertip. Relative paths are resolved against this file's folder.
finger: thumb
description: "replaying the microTac twin's recording (simulated), shipped model"
source:
  type: replay
  path: ../../recordings/thumb
  rate_hz: null           # the recorded time_s column (60 Hz)
  loop: true
processing:
  gray: true
  bbox: null              # the recording is already the whole frame, stored at 240x135
  size: [160, 90]         # as the shipped model (weights/thumb/model.pt.json); the paper's is 240x135
  interpolation: area
  threshold: null
  circle_mask_radius: null
reference: ../../recordings/thumb/processed_images/image_0.png
model:
  weights: ../../weights/thumb/model.pt   # standard transfer (docs/models/README.md)
  runtime: onnx           # runs the model.onnx exported beside it (no torch); torch gives the same to 1e-4
node:
  host: 127.0.0.1
  port: 9101
  object_id: microtac.sensor.thumb
  name_server:
    host: 127.0.0.1
    port: 9090
