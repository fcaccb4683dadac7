# qfsitl SITL stack: router, vehicle, offboard controller and recorder.
#   docker compose -f docker/compose.yaml up --build
#   docker compose -f docker/compose.yaml stop   # SIGTERM: the recorder finalizes the MCAP
# The recording lands in docker/data/run.mcap.
# A ground station on the host: add the host-network override, which puts every service on
# the host's loopback (Linux), so the vehicle's ground-station stream reaches QGroundControl:
#   docker compose -f docker/compose.yaml -f docker/compose.host.yaml up --build
#
# Network: loopback only. vehicle, offboard and recorder join the router's network
# namespace (network_mode: service:router), so zenoh (tcp/127.0.0.1:7447) and the MAVLink
# link between vehicle and offboard (UDP on 127.0.0.1, PX4-style ports) stay on 127.0.0.1
# inside that namespace. No port is published to the host.
name: qfsitl

x-qfsitl: &qfsitl
  image: qfsitl:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true               # forwards SIGTERM/SIGINT to qfsitl
  stop_signal: SIGTERM
  stop_grace_period: 20s

services:
  router:
    <<: *qfsitl
    command: ["qfsitl", "router", "--port", "7447"]

  vehicle:
    <<: *qfsitl
    network_mode: "service:router"
    depends_on: [router]
    command:
      - qfsitl
      - vehicle
      - --lockstep
      - --mission
      - missions/steps.yaml
      - --zenoh-config
      - /etc/qfsitl/zenoh-client.json5

  offboard:
    <<: *qfsitl
    network_mode: "service:router"
    depends_on: [router, vehicle]
    command:
      - qfsitl
      - offboard
      - --mission
      - missions/steps.yaml
      - --zenoh-config
      - /etc/qfsitl/zenoh-client.json5

  recorder:
    <<: *qfsitl
    network_mode: "service:router"
    depends_on: [router]
    volumes:
      - ./data:/data
    command:
      - qfsitl
      - record
      - --out
      - /data/run.mcap
      - --zenoh-config
      - /etc/qfsitl/zenoh-client.json5
