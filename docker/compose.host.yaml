# Override: every service on the host's network (Linux), so 127.0.0.1 is the host's loopback
# and a ground station on the host hears the vehicle on its ground-station UDP port
# (README, "Ports and frames"; QGroundControl connects by itself, MAVProxy with --master=udpin:).
#   docker compose -f docker/compose.yaml -f docker/compose.host.yaml up --build
services:
  router:
    network_mode: host
  vehicle:
    network_mode: host
  offboard:
    network_mode: host
  recorder:
    network_mode: host
