# uam-sitl in containers: one service per role of `uam-sitl up --role` for vehicle instance 0 (sysid 1),
# one image for all; each container is one "host" of INTERFACES.md "Across hosts".
#   docker compose -f docker/compose.yaml up --build            # router, plant, autopilot, arm controller
#   docker compose -f docker/compose.yaml --profile gcs up      # ... and the ground station flying the paper
# The bus is authenticated: the credentials service writes one set of Zenoh credentials (docs/SECURITY.md)
# into the zenoh volume before the others start, and every role joins with its own files from there.
# Services reach each other by service name; a ground station on the host (QGroundControl, MAVProxy,
# MAVSDK) talks to the autopilot through the published UDP ports (see docker/README.md).
name: uam-sitl

x-uam: &uam
  image: uam-sitl:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: "no"
  stop_grace_period: 5s   # every process exits within 5 s of SIGTERM with its log flushed
  init: true
  volumes:
    - runs:/home/uam/runs
    - zenoh:/home/uam/zenoh

x-credentials: &credentials
  credentials: {condition: service_completed_successfully}

services:
  credentials:
    <<: *uam
    # fresh bus credentials for this `up`, mode 0600, read by the roles below (uam-sitl zenoh-credentials)
    command: ["uam-sitl", "zenoh-credentials", "/home/uam/zenoh"]

  router:
    <<: *uam
    command: ["uam-sitl", "up", "--role", "router", "--router", "tcp/0.0.0.0:7447",
              "--zenoh-credentials", "/home/uam/zenoh", "--run-dir", "/home/uam/runs/router"]
    expose: ["7447"]
    depends_on: *credentials

  sim:
    <<: *uam
    # the PX4 simulator API server listens on 4560 on every interface of its container
    command: ["uam-sitl", "up", "--role", "sim", "--router", "tcp/router:7447", "--host", "0.0.0.0",
              "--speed", "${UAM_SPEED:-1}", "--disturbance", "${UAM_DISTURBANCE:-none}",
              "--zenoh-credentials", "/home/uam/zenoh", "--run-dir", "/home/uam/runs/sim"]
    expose: ["4560"]
    depends_on: {<<: *credentials, router: {condition: service_started}}

  autopilot:
    <<: *uam
    # plant at sim:4560; the GCS link is bound to 18570 and the offboard API link to 14580, published
    # below: a ground station on the host that sends to them first is answered on the same socket.
    command: ["uam-sitl", "up", "--role", "autopilot", "--router", "tcp/router:7447", "--host", "sim",
              "--controller", "${UAM_CONTROLLER:-ismc}", "--zenoh-credentials", "/home/uam/zenoh",
              "--run-dir", "/home/uam/runs/autopilot"]
    ports:
      - "18570:18570/udp"   # MAVLink GCS link (QGroundControl: UDP link to 127.0.0.1:18570)
      - "14580:14580/udp"   # MAVLink offboard API link (MAVSDK: udpout://127.0.0.1:14580)
    depends_on: {<<: *credentials, router: {condition: service_started}, sim: {condition: service_started}}

  arm:
    <<: *uam
    command: ["uam-sitl", "up", "--role", "arm", "--router", "tcp/router:7447",
              "--controller", "${UAM_CONTROLLER:-ismc}", "--zenoh-credentials", "/home/uam/zenoh",
              "--run-dir", "/home/uam/runs/arm"]
    depends_on: {<<: *credentials, router: {condition: service_started}}

  gcs:
    <<: *uam
    profiles: ["gcs"]
    # flies the paper's sequence against the autopilot above; results in the runs volume. It shares the
    # plant's network namespace: the autopilot sends its GCS stream to the host it was given (--host sim,
    # port 14550), where this ground station listens.
    network_mode: "service:sim"
    command: ["uam-gcs", "paper", "--case", "${UAM_CASE:-1}", "--controller", "${UAM_CONTROLLER:-ismc}",
              "--listen", "0.0.0.0", "--out", "/home/uam/runs/gcs"]
    depends_on: [sim, autopilot, arm]

volumes:
  runs:
  zenoh:
