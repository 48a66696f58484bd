# One image for every role of the farm: name server, sensor node, control PC.
#   docker build -f docker/Dockerfile -t microtac-farm .
#   docker run --network host microtac-farm farm ns --host 10.0.0.1
#   docker run --network host --device /dev/v4l/by-id/usb-...-video-index0 \
#       microtac-farm farm sensor --config configs/sensors/index.yaml --host 10.0.0.12 --ns-host 10.0.0.1
# Pyro5 URIs carry the node's address: use host networking (or node.nat_host/nat_port), never 0.0.0.0.
# TORCH_SPEC picks the torch build; pass PIP_INDEX_URL/PIP_EXTRA_INDEX_URL as build args to take a
# CPU-only or a Jetson (JetPack) wheel index instead of PyPI's default CUDA build.
FROM python:3.11-slim
ARG TORCH_SPEC=torch
# --build-arg EXTRAS=node --build-arg TORCH_SPEC= builds a sensor node's image: no torch, scipy, matplotlib
ARG EXTRAS=control,train
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 v4l-utils \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/microtac-farm
RUN if [ -n "${TORCH_SPEC}" ]; then pip install --no-cache-dir "${TORCH_SPEC}"; fi
COPY pyproject.toml README.md ./
COPY microtac_farm ./microtac_farm
COPY control_pc ./control_pc
RUN pip install --no-cache-dir ".[${EXTRAS}]"
COPY configs ./configs
COPY weights ./weights
ENTRYPOINT []
CMD ["farm", "--help"]
