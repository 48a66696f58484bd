# The real rig: `docker compose -f docker/compose.rig.yaml up` (a file of its own, not an override
# of compose.yaml: the same services less the world, so nothing of the simulation needs undoing).
# Every service uses host networking (the Jetsons and the control PC on the rig's network; each
# sensor service runs on its own Jetson, e.g. with DOCKER_HOST=ssh://jetson-index), the sensors
# read their microTac cameras mapped by id, and the controller drives the SoftHand and the UR5.
# No world service: the experimenter is the person at the controller's console.
# Mutual TLS everywhere: `farm certs tls/` makes the certificates (docs/security.md); each machine's
# MICROTAC_TLS_DIR (default ./tls, beside this file) holds ca.crt and its own NAME.crt / NAME.key.
# A service that exits on its own is restarted; `farm ping` (with the service's own certificate)
# is its health check (docs/reliability.md).
x-farm: &farm
  image: microtac-farm
  build: {context: .., dockerfile: docker/Dockerfile}
  restart: unless-stopped
  network_mode: host
  volumes: ["${MICROTAC_TLS_DIR:-./tls}:/etc/microtac-farm/tls:ro"]

x-health: &health {interval: 5s, timeout: 4s, retries: 3, start_period: 60s}

x-sensor: &sensor
  <<: *farm
  depends_on: [ns]

services:
  ns:
    <<: *farm
    command: ["farm", "ns", "--host", "10.0.0.1", "--port", "9090", "--tls", "/etc/microtac-farm/tls"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "--tls", "/etc/microtac-farm/tls", "--tls-as", "ns", "PYRO:Pyro.NameServer@10.0.0.1:9090"]

  sensor-thumb:
    <<: *sensor
    devices: ["/dev/v4l/by-id/usb-microtac-thumb-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/thumb.yaml"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "--tls", "/etc/microtac-farm/tls", "--tls-as", "thumb", "PYRO:microtac.sensor.thumb@10.0.0.11:9101"]

  sensor-index:
    <<: *sensor
    devices: ["/dev/v4l/by-id/usb-microtac-index-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/index.yaml"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "--tls", "/etc/microtac-farm/tls", "--tls-as", "index", "PYRO:microtac.sensor.index@10.0.0.12:9102"]

  sensor-middle:
    <<: *sensor
    devices: ["/dev/v4l/by-id/usb-microtac-middle-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/middle.yaml"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "--tls", "/etc/microtac-farm/tls", "--tls-as", "middle", "PYRO:microtac.sensor.middle@10.0.0.13:9103"]

  sensor-ring:
    <<: *sensor
    devices: ["/dev/v4l/by-id/usb-microtac-ring-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/ring.yaml"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "--tls", "/etc/microtac-farm/tls", "--tls-as", "ring", "PYRO:microtac.sensor.ring@10.0.0.14:9104"]

  sensor-little:
    <<: *sensor
    devices: ["/dev/v4l/by-id/usb-microtac-little-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/little.yaml"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "--tls", "/etc/microtac-farm/tls", "--tls-as", "little", "PYRO:microtac.sensor.little@10.0.0.15:9105"]

  controller:
    <<: *farm
    restart: "no"             # one experiment, then done
    depends_on: [ns]
    stdin_open: true          # the experimenter answers the prompts (pour the rice, ...)
    tty: true
    devices: ["/dev/serial/by-id/usb-qbrobotics-softhand-if00:/dev/softhand"]
    volumes: ["../outputs:/outputs", "${MICROTAC_TLS_DIR:-./tls}:/etc/microtac-farm/tls:ro"]
    command: ["farm", "run", "exp1", "--farm", "10.0.0.1:9090", "--hand", "softhand:/dev/softhand",
              "--arm", "ur5:10.0.0.2", "--tls", "/etc/microtac-farm/tls", "--pin", "configs/sensors/rig",
              "--out", "/outputs"]
