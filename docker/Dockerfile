# qfsitl SITL image: the project installed as the README does, in a venv at /opt/venv.
# Build from the repository root:  docker build -f docker/Dockerfile -t qfsitl .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

COPY . /src
RUN python -m venv /opt/venv && /opt/venv/bin/pip install /src
ENV PATH=/opt/venv/bin:$PATH

# zenoh configs (loopback only: the compose services share one network namespace).
COPY docker/zenoh-router.json5 docker/zenoh-client.json5 /etc/qfsitl/

# Missions are read relative to the source tree (missions/steps.yaml).
WORKDIR /src
VOLUME ["/data"]
ENTRYPOINT []
CMD ["qfsitl", "--help"]
