# The real rig: `docker compose -f docker/compose.yaml -f docker/compose.rig.yaml up`.
# Every service uses host networking (the Jetsons and the control PC on the rig's network; each
# sensor service runs on its own Jetson, e.g. with DOCKER_HOST=ssh://jetson-index), the sensors
# read their microTac cameras mapped by id, and the controller drives the SoftHand and the UR5.
# No world service: the experimenter is the person at the controller's console.
services:
  ns:
    network_mode: host
    networks: !reset null
    command: ["farm", "ns", "--host", "10.0.0.1", "--port", "9090"]
    healthcheck: {test: ["CMD", "farm", "ping", "--quiet", "PYRO:Pyro.NameServer@10.0.0.1:9090"]}

  world:
    profiles: ["simulation"]   # not started on the rig

  sensor-thumb:
    network_mode: host
    networks: !reset null
    depends_on: !reset [ns]
    devices: ["/dev/v4l/by-id/usb-microtac-thumb-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/thumb.yaml"]
    healthcheck: {test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.thumb@10.0.0.11:9101"]}

  sensor-index:
    network_mode: host
    networks: !reset null
    depends_on: !reset [ns]
    devices: ["/dev/v4l/by-id/usb-microtac-index-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/index.yaml"]
    healthcheck: {test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.index@10.0.0.12:9102"]}

  sensor-middle:
    network_mode: host
    networks: !reset null
    depends_on: !reset [ns]
    devices: ["/dev/v4l/by-id/usb-microtac-middle-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/middle.yaml"]
    healthcheck: {test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.middle@10.0.0.13:9103"]}

  sensor-ring:
    network_mode: host
    networks: !reset null
    depends_on: !reset [ns]
    devices: ["/dev/v4l/by-id/usb-microtac-ring-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/ring.yaml"]
    healthcheck: {test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.ring@10.0.0.14:9104"]}

  sensor-little:
    network_mode: host
    networks: !reset null
    depends_on: !reset [ns]
    devices: ["/dev/v4l/by-id/usb-microtac-little-video-index0"]
    command: ["farm", "sensor", "--config", "configs/sensors/rig/little.yaml"]
    healthcheck: {test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.little@10.0.0.15:9105"]}

  controller:
    network_mode: host
    networks: !reset null
    depends_on: !reset [ns]
    stdin_open: true          # the experimenter answers the prompts (pour the rice, ...)
    tty: true
    devices: ["/dev/serial/by-id/usb-qbrobotics-softhand-if00:/dev/softhand"]
    command: ["farm", "run", "exp1", "--farm", "10.0.0.1:9090", "--hand", "softhand:/dev/softhand",
              "--arm", "ur5:10.0.0.2", "--out", "/outputs"]
