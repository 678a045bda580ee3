# cagetrack's containerized mission. Run it with docker/e2e.sh (builds, waits with a time
# limit, collects results, tears down, exits with the mission's verdict), or by hand:
#
#   docker compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from mission-runner
#
# Variables (docker/e2e.sh sets them all):
#   CAGETRACK_IMAGE     image with the `cagetrack` entrypoint        (cagetrack:local)
#   CAGETRACK_PROJECT   prefix of the container names                (cagetrack)
#   CAGETRACK_RESULTS   host folder for the results                  (./results, beside this file)
#   CAGETRACK_MISSIONS  host folder with extra scenario files, at /missions (./scenarios)
#   CAGETRACK_SCENARIO  the mission: a bundled name or /missions/FILE.toml (sea-trial)
#   CAGETRACK_UID/GID   who owns the results                         (0:0)
#
# Networks: `vehicle` carries the vehicle side (sim bridge, vehicle agent), `ground` the
# ground station's side; only the Zenoh router is on both, so whatever crosses between them
# is routed by it. Both are internal: nothing here needs to leave the machine.
#
# The Zenoh router: where a registry is reachable, Zenoh's own router image does the same job
# (image: eclipse/zenoh:1.10.2, with `--listen tcp/0.0.0.0:7447 --no-multicast-scouting`).
# Here it is our own image running a zenoh session in router mode (cagetrack/zenoh_router.py).

x-cagetrack: &cagetrack
  image: ${CAGETRACK_IMAGE:-cagetrack:local}
  init: true
  environment:
    HOME: /tmp

services:
  zenoh-router:
    <<: *cagetrack
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-zenoh-router
    command: ["zenoh-router", "--listen", "tcp/0.0.0.0:7447"]
    networks: [vehicle, ground]
    healthcheck:
      test: ["CMD-SHELL", "python3 -c \"import socket; socket.create_connection(('127.0.0.1', 7447), 2)\""]
      interval: 2s
      timeout: 3s
      retries: 15
      start_period: 2s

  # Proof that the router routes: two zenoh clients on *different* networks, each connected
  # only to the router; the ground-side one asks, the vehicle-side one answers.
  zenoh-probe-vehicle:
    <<: *cagetrack
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-zenoh-probe-vehicle
    entrypoint: ["python3", "-m", "cagetrack.zenoh_router"]
    command: ["serve", "--connect", "tcp/zenoh-router:7447", "--count", "1", "--timeout", "90"]
    networks: [vehicle]
    depends_on: [zenoh-router]

  zenoh-probe-ground:
    <<: *cagetrack
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-zenoh-probe-ground
    entrypoint: ["python3", "-m", "cagetrack.zenoh_router"]
    command: ["ask", "--connect", "tcp/zenoh-router:7447", "--message", "cagetrack e2e ping", "--timeout", "60"]
    networks: [ground]
    depends_on: [zenoh-router, zenoh-probe-vehicle]

  # TODO(issue 3): the sim bridge (plant, cage, sensors; HIL to the agent). Not on main yet.
  # Command lines below follow branch issue3 as of 58d46ee (`cagetrack sim-bridge --link`,
  # `cagetrack agent --link --scenario`, `cagetrack gcs run --link --tlog`); they are NOT
  # run here and NOT claimed to work. Enabling them: uncomment, and give the mission runner
  # the ground station's command.
  # sim-bridge:
  #   <<: *cagetrack
  #   container_name: ${CAGETRACK_PROJECT:-cagetrack}-sim-bridge
  #   command: ["sim-bridge", "--link", "zenoh:tcp/zenoh-router:7447", "--trace", "/results/sim-trace.csv"]
  #   networks: [vehicle]
  #   depends_on: [zenoh-router]
  #   volumes: ["${CAGETRACK_RESULTS:-./results}:/results"]
  #
  # TODO(issue 3): the vehicle agent (modes, controllers, mission executor).
  # agent:
  #   <<: *cagetrack
  #   container_name: ${CAGETRACK_PROJECT:-cagetrack}-agent
  #   command: ["agent", "--link", "zenoh:tcp/zenoh-router:7447", "--scenario", "${CAGETRACK_SCENARIO:-sea-trial}"]
  #   networks: [vehicle]
  #   depends_on: [zenoh-router]

  # The mission runner. TODO(issue 3): becomes the ground station flying the mission over
  # the router, recording .tlog (and .rrd), then judging it, e.g.
  #   ["gcs", "run", "--link", "zenoh:tcp/zenoh-router:7447", "--tlog", "/results/mission.tlog",
  #    "--events", "/results/events.jsonl", "--no-commands"]
  # followed by the same [expect] judgement (gcs.mission_check.judge) on what it recorded.
  # Until then it flies the same scenario in process and judges it by the same criteria:
  # exit 0 = the mission met them, 1 = it did not, 2 = bad input.
  mission-runner:
    <<: *cagetrack
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-mission-runner
    user: "${CAGETRACK_UID:-0}:${CAGETRACK_GID:-0}"
    command: ["mission-check", "${CAGETRACK_SCENARIO:-sea-trial}", "--out", "/results/mission"]
    networks: [ground]
    depends_on: [zenoh-router]
    volumes:
      - ${CAGETRACK_RESULTS:-./results}:/results
      - ${CAGETRACK_MISSIONS:-./scenarios}:/missions:ro

networks:
  vehicle:
    internal: true
  ground:
    internal: true
