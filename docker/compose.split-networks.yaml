# Scenario "split-networks" (on top of compose.yaml): the vehicle's own wiring stays on the
# vehicle network - the HIL link between sim bridge and agent is plain UDP there, as a
# vehicle's internal bus would be - and the ground station reaches the vehicle only through
# the Zenoh router. Two probes prove the separation from each side: the ground network
# knows the router but not the sim bridge or the agent, and the vehicle network does not
# know the ground station. (Commands are strings, as in compose.yaml: podman-compose 1.0.3
# would append lists.)
services:
  agent:
    command: agent --link zenoh:tcp/zenoh-router:7447 --scenario ${CAGETRACK_SCENARIO:-sea-trial} --hil udpin:0.0.0.0:14560
  sim-bridge:
    command: sim-bridge ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tcp/zenoh-router:7447 --hil udpout:agent:14560 --trace /results/vehicle/sim-trace.csv
  ground-probe:
    image: ${CAGETRACK_IMAGE:-cagetrack:local}
    init: true
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-ground-probe
    entrypoint: ["python3", "-m", "cagetrack.netcheck"]
    command: ["--reach", "zenoh-router:7447", "--unknown", "agent", "--unknown", "sim-bridge"]
    networks: [ground]
    depends_on: [zenoh-router]
  vehicle-probe:
    image: ${CAGETRACK_IMAGE:-cagetrack:local}
    init: true
    container_name: ${CAGETRACK_PROJECT:-cagetrack}-vehicle-probe
    entrypoint: ["python3", "-m", "cagetrack.netcheck"]
    command: ["--reach", "zenoh-router:7447", "--unknown", "mission-runner"]
    networks: [vehicle]
    depends_on: [zenoh-router]
