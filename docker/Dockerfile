# One image for every role of the farm: name server, sensor node, control PC.
#   docker build -f docker/Dockerfile -t microtac-farm .
#   docker run --network host microtac-farm farm ns --host 10.0.0.1
#   docker run --network host --device /dev/v4l/by-id/usb-...-video-index0 \
#       microtac-farm farm sensor --config configs/sensors/rig/index.yaml --ns-host 10.0.0.1
# Pyro5 URIs carry the node's address: use host networking (or node.nat_host/nat_port), never 0.0.0.0.
# TORCH_SPEC picks the torch build; pass PIP_INDEX_URL/PIP_EXTRA_INDEX_URL as build args to take a
# CPU-only or a Jetson (JetPack) wheel index instead of PyPI's default CUDA build.
#
# The package is installed as a user installs it (`pip install .`, not editable): configs/, weights/
# and recordings/ come with it as package data (`farm paths` shows where), the source is removed,
# and the working folder /farm is empty (runs write /farm/outputs unless --out says otherwise).
# Mount a folder and set MICROTAC_FARM_DATA to use configs and weights of your own.
# tests/test_install.py replays the COPY and RUN pip steps below and runs the result.
FROM python:3.11-slim
ARG TORCH_SPEC=torch
# --build-arg EXTRAS=node --build-arg TORCH_SPEC= builds a sensor node's image: no torch, scipy, matplotlib
ARG EXTRAS=control,train
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 v4l-utils \
    && rm -rf /var/lib/apt/lists/*
RUN if [ -n "${TORCH_SPEC}" ]; then pip install --no-cache-dir "${TORCH_SPEC}"; fi
COPY pyproject.toml setup.py README.md /tmp/microtac-farm/
COPY microtac_farm /tmp/microtac-farm/microtac_farm
COPY control_pc /tmp/microtac-farm/control_pc
COPY configs /tmp/microtac-farm/configs
COPY weights /tmp/microtac-farm/weights
COPY recordings /tmp/microtac-farm/recordings
RUN pip install --no-cache-dir "/tmp/microtac-farm[${EXTRAS}]" && rm -rf /tmp/microtac-farm
WORKDIR /farm
ENTRYPOINT []
CMD ["farm", "--help"]
