# The farm as containers, on mock hardware: a name server, the simulated world, five sensor
# nodes rendering the world's contacts with the microTac twin and running the shipped models,
# and the controller running experiment 1. `docker compose -f docker/compose.yaml up` from the
# repository root; results appear in ./outputs. The real rig has its own file, docker/compose.rig.yaml.
#
# Pyro5 URIs carry the address a daemon listens on, so every service has a fixed address on the
# farm network and listens on it (never 0.0.0.0); the name server is given explicitly everywhere.
#
# The world and the nodes take state-changing calls (move the hand, take a reference) only from the
# controller, which presents the run's control token: set one before `up`, e.g.
# `export MICROTAC_CONTROL_TOKEN=$(openssl rand -hex 16)` (docs/security.md).
#
# A service that exits on its own (killed, or a node whose camera gave up: exit code 3) is
# restarted; `farm ping` is every service's health check (docs/reliability.md).
x-farm: &farm
  image: microtac-farm
  build: {context: .., dockerfile: docker/Dockerfile}
  restart: unless-stopped
  environment:
    MICROTAC_CONTROL_TOKEN: "${MICROTAC_CONTROL_TOKEN:?set MICROTAC_CONTROL_TOKEN to a secret (docs/security.md)}"

x-health: &health {interval: 5s, timeout: 4s, retries: 3, start_period: 60s}

x-sensor: &sensor
  <<: *farm
  depends_on: [ns, world]

services:
  ns:
    <<: *farm
    command: ["farm", "ns", "--host", "172.28.0.2", "--port", "9090"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:Pyro.NameServer@172.28.0.2:9090"]
    networks: {farm: {ipv4_address: 172.28.0.2}}

  world:
    <<: *farm
    depends_on: [ns]
    command: ["farm", "world", "--host", "172.28.0.3", "--port", "9110",
              "--ns-host", "172.28.0.2", "--ns-port", "9090"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.world@172.28.0.3:9110"]
    networks: {farm: {ipv4_address: 172.28.0.3}}

  sensor-thumb:
    <<: *sensor
    command: ["farm", "sensor", "--config", "configs/sensors/live/thumb.yaml", "--host", "172.28.0.11",
              "--port", "9101", "--ns-host", "172.28.0.2", "--ns-port", "9090",
              "--set", "source.world.ns_host=172.28.0.2",
              "--set", "model={weights: weights/thumb/model.pt, runtime: onnx}"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.thumb@172.28.0.11:9101"]
    networks: {farm: {ipv4_address: 172.28.0.11}}

  sensor-index:
    <<: *sensor
    command: ["farm", "sensor", "--config", "configs/sensors/live/index.yaml", "--host", "172.28.0.12",
              "--port", "9102", "--ns-host", "172.28.0.2", "--ns-port", "9090",
              "--set", "source.world.ns_host=172.28.0.2",
              "--set", "model={weights: weights/index/model.pt, runtime: onnx}"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.index@172.28.0.12:9102"]
    networks: {farm: {ipv4_address: 172.28.0.12}}

  sensor-middle:
    <<: *sensor
    command: ["farm", "sensor", "--config", "configs/sensors/live/middle.yaml", "--host", "172.28.0.13",
              "--port", "9103", "--ns-host", "172.28.0.2", "--ns-port", "9090",
              "--set", "source.world.ns_host=172.28.0.2",
              "--set", "model={weights: weights/middle/model.pt, runtime: onnx}"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.middle@172.28.0.13:9103"]
    networks: {farm: {ipv4_address: 172.28.0.13}}

  sensor-ring:
    <<: *sensor
    command: ["farm", "sensor", "--config", "configs/sensors/live/ring.yaml", "--host", "172.28.0.14",
              "--port", "9104", "--ns-host", "172.28.0.2", "--ns-port", "9090",
              "--set", "source.world.ns_host=172.28.0.2",
              "--set", "model={weights: weights/ring/model.pt, runtime: onnx}"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.ring@172.28.0.14:9104"]
    networks: {farm: {ipv4_address: 172.28.0.14}}

  sensor-little:
    <<: *sensor
    command: ["farm", "sensor", "--config", "configs/sensors/live/little.yaml", "--host", "172.28.0.15",
              "--port", "9105", "--ns-host", "172.28.0.2", "--ns-port", "9090",
              "--set", "source.world.ns_host=172.28.0.2",
              "--set", "model={weights: weights/little/model.pt, runtime: onnx}"]
    healthcheck:
      <<: *health
      test: ["CMD", "farm", "ping", "--quiet", "PYRO:microtac.sensor.little@172.28.0.15:9105"]
    networks: {farm: {ipv4_address: 172.28.0.15}}

  controller:
    <<: *farm
    restart: "no"             # one experiment, then done
    depends_on: [ns, world, sensor-thumb, sensor-index, sensor-middle, sensor-ring, sensor-little]
    command: ["farm", "run", "exp1", "--farm", "172.28.0.2:9090", "--out", "/outputs"]
    volumes: ["../outputs:/outputs"]
    networks: {farm: {ipv4_address: 172.28.0.20}}

networks:
  farm:
    ipam:
      config: [{subnet: 172.28.0.0/24}]
