# cagetrack's containerized mission: the three MAVLink processes of issue 3, one container
# each, and a Zenoh router between them. Run it with docker/e2e.sh (builds, starts in
# order, waits with a time limit, collects results, tears down, exits with the mission's
# verdict), or by hand with Docker Compose v2 (the depends_on conditions order the start):
#
#   docker compose -f docker/compose.yaml up --exit-code-from mission-runner
#   docker compose -f docker/compose.yaml down
#
# Scenario variants are override files on top of this one (podman-compose 1.0.3 has no
# profiles): compose.gcs-restart.yaml (real time; e2e.sh stops the ground station 20 s
# mid-mission), compose.gcs-disconnect.yaml (real time; e2e.sh cuts the ground station's
# network mid-mission and the vehicle's failsafe must surface), compose.split-networks.yaml (HIL over UDP on the vehicle network, an
# isolation probe on the ground network) and compose.tls.yaml (the router on TLS with mutual
# authentication and access control; e2e.sh makes the certificates).
#
# Variables (docker/e2e.sh sets them all):
#   CAGETRACK_IMAGE     image with the `cagetrack` entrypoint        (cagetrack:local)
#   CAGETRACK_PROJECT   prefix of the container names                (cagetrack)
#   CAGETRACK_RESULTS   host folder for the results                  (./results, beside this file)
#   CAGETRACK_MISSIONS  host folder with extra scenario files, at /missions (./scenarios)
#   CAGETRACK_SCENARIO  the mission: a bundled name or /missions/FILE.toml (sea-trial)
#   CAGETRACK_UID/GID   who owns the results                         (0:0)
#   CAGETRACK_MISSION_TIMEOUT  the ground station gives up after (s) (600)
#   CAGETRACK_GCS_PEER_TIMEOUT the ground station counts the vehicle lost after (s) (10)
#
# Networks: `vehicle` carries the vehicle side (sim bridge and vehicle agent), `ground` the
# ground station's side; only the Zenoh router is on both, so every frame between the ground
# station and the vehicle is routed by it (all three are Zenoh clients of the router).
# Both networks are internal: nothing here needs to leave the machine.
#
# The Zenoh router: where a registry is reachable, Zenoh's own router image does the same job
# (image: eclipse/zenoh:1.10.2, with `--listen tcp/0.0.0.0:7447 --no-multicast-scouting`).
# Here it is our own image running a zenoh session in router mode (cagetrack/zenoh_router.py).

x-cagetrack: &cagetrack
  image: ${CAGETRACK_IMAGE:-cagetrack:local}
  init: true
  environment:
    HOME: /tmp

x-writer: &writer
  user: "${CAGETRACK_UID:-0}:${CAGETRACK_GID:-0}"
  volumes:
    - ${CAGETRACK_RESULTS:-./results}:/results
    - ${CAGETRACK_MISSIONS:-./scenarios}:/missions:ro

services:
  zenoh-router:
    <<: *cagetrack
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-zenoh-router
    # (strings, not lists, here and below: podman-compose 1.0.3 appends an override file's list to this one)
    command: router --listen tcp/0.0.0.0:7447
    networks: [vehicle, ground]
    healthcheck:
      test: ["CMD-SHELL", "python3 -c \"import socket; socket.create_connection(('127.0.0.1', 7447), 2)\""]
      interval: 2s
      timeout: 3s
      retries: 15
      start_period: 2s

  # The mission runner: the ground station (cage relay, heartbeats, .tlog recording) flying
  # the mission over Zenoh through the router, lockstep, then judging what it recorded by
  # the scenario's [expect] criteria: exit 0 pass, 1 failed, 2 bad input, 3 no mission.
  # Healthy once its links are open (the ready file), so the vehicle side starts after it.
  mission-runner:
    <<: [*cagetrack, *writer]
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-mission-runner
    command: gcs fly ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tcp/zenoh-router:7447?listen=0 --out /results/mission --ready-file /tmp/gcs-ready --timeout ${CAGETRACK_MISSION_TIMEOUT:-600} --peer-timeout ${CAGETRACK_GCS_PEER_TIMEOUT:-10}
    networks: [ground]
    depends_on:
      zenoh-router: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "test", "-f", "/tmp/gcs-ready"]
      interval: 1s
      timeout: 3s
      retries: 60
      start_period: 1s

  # The vehicle agent: modes, controllers, mission executor (lockstep on the HIL link).
  agent:
    <<: [*cagetrack, *writer]
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-agent
    # (a string, not a list: podman-compose 1.0.3 appends an override file's list to this one)
    command: agent --link zenoh:tcp/zenoh-router:7447 --scenario ${CAGETRACK_SCENARIO:-sea-trial}
    networks: [vehicle]
    depends_on:
      mission-runner: {condition: service_healthy}
    # Healthy once its Zenoh session is connected to the router (its only way to the ground
    # station): the next container starts only then. Starting one container makes Podman
    # reload aardvark-dns, and a name looked up during that moment can fail (the likely cause of
    # one agent start that failed "Unable to connect to tcp/zenoh-router:7447" as the sim bridge
    # started beside it).
    healthcheck:
      test: ["CMD", "python3", "-m", "cagetrack.netcheck", "--connected", "7447"]
      interval: 2s
      timeout: 5s
      retries: 15
      start_period: 2s

  # The sim bridge: plant, cage and sensors; HIL to the agent, the cage sensor to the ground.
  # Its trace (the vehicle side's truth) goes to results/vehicle/.
  sim-bridge:
    <<: [*cagetrack, *writer]
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-sim-bridge
    command: sim-bridge ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tcp/zenoh-router:7447 --trace /results/vehicle/sim-trace.csv
    networks: [vehicle]
    depends_on:
      agent: {condition: service_healthy}
    healthcheck:  # connected to the router, as the agent
      test: ["CMD", "python3", "-m", "cagetrack.netcheck", "--connected", "7447"]
      interval: 2s
      timeout: 5s
      retries: 15
      start_period: 2s

networks:
  vehicle:
    internal: true
  ground:
    internal: true
