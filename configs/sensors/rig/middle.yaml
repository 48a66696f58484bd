# Sensor node of the middle fingertip on the real rig: its microTac's USB camera (by id, so the
# mapping survives reboots and re-plugging; edit the id to your camera's, `ls /dev/v4l/by-id/`),
# 1280x720 MJPG, the shipped model. The reference frame is taken at the start of each grasp
# (the control PC calls capture_reference() with the hand open).
finger: middle
description: "microTac camera (real sensor)"
source:
  type: camera
  device: /dev/v4l/by-id/usb-microtac-middle-video-index0
  width: 1280
  height: 720
  fps: 60
processing:
  gray: true
  bbox: null              # the camera's crop box, calibrated per sensor: [x0, y0, x1, y1]
  size: [160, 90]         # as the shipped models (weights/middle/model.pt.json)
  interpolation: area
  threshold: null
  circle_mask_radius: null
reference: null
model:
  weights: ../../../weights/middle/model.pt
  runtime: onnx
node:
  host: 10.0.0.13        # this Jetson's address on the rig's network
  port: 9103
  object_id: microtac.sensor.middle
  name_server:
    host: 10.0.0.1
    port: 9090
  # mutual TLS: middle.crt, middle.key and ca.crt from `farm certs` (docs/security.md)
  tls_dir: /etc/microtac-farm/tls
