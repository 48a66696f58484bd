# Sensor node of the middle fingertip.
# Until the microTac twin's recordings exist (issue 3) this node replays REAL TacTip frames from the
# Bristol lab (sensor cr_tactip, a larger TacTip, not a microTac) and runs no model: its readings
# carry SSIM only, no forces. Relative paths are resolved against this file's folder.
finger: middle
description: "replaying real TacTip frames (cr_tactip, Bristol lab; not a microTac), no model"
source:
  type: replay
  path: ../../../shared/data/tactip_real/cr_tactip/train
  rate_hz: 60
  loop: true
  start: 960          # each finger starts at a different frame
processing:
  gray: true
  bbox: null              # these frames are already cropped to the dome (420x420)
  size: [240, 135]        # width, height, as the paper
  interpolation: bilinear
  threshold: null         # already thresholded by the lab
  circle_mask_radius: null
reference: ../../../shared/data/tactip_real/cr_tactip/train/processed_images/image_0.png
model: null
node:
  host: 127.0.0.1
  port: 9103
  object_id: microtac.sensor.middle
  name_server:
    host: 127.0.0.1
    port: 9090
