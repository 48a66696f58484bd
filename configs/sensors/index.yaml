# Sensor node of the index fingertip.
# It replays the microTac digital twin's committed recording of this fingertip (simulated frames,
# not a real sensor; regenerate with `farm twin-record --out recordings`) and runs no model yet
# (weights come in a later issue): its readings carry SSIM only, no forces. Relative paths are
# resolved against this file's folder.
finger: index
description: "replaying the microTac twin's recording (simulated), no model"
source:
  type: replay
  path: ../../recordings/index
  rate_hz: null           # the recorded time_s column (60 Hz)
  loop: true
processing:
  gray: true
  bbox: null              # the recording is already the whole frame, stored at 240x135
  size: [240, 135]        # width, height, as the paper
  interpolation: bilinear
  threshold: null
  circle_mask_radius: null
reference: ../../recordings/index/processed_images/image_0.png
model: null
node:
  host: 127.0.0.1
  port: 9102
  object_id: microtac.sensor.index
  name_server:
    host: 127.0.0.1
    port: 9090
