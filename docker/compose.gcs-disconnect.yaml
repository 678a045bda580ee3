# Scenario "gcs-disconnect" (on top of compose.yaml): the mission in real time, with the
# vehicle's own log; docker/e2e.sh --case gcs-disconnect disconnects the ground station's
# container from its network mid-mission (after the hand-off) and connects it again some
# seconds later. The scenario (docker/scenarios/ground-loss.toml) sets FS_GCS_ENABLE to
# surface: the vehicle must enter SURFACE FS_GCS_TIMEOUT after the last ground heartbeat it
# heard and rise, which `cagetrack gcs check-failsafe` checks from the ground's .tlog, the
# vehicle's own log and the sim bridge's truth. Commands are strings, as in compose.yaml.
services:
  agent:
    command: agent --link zenoh:tcp/zenoh-router:7447 --scenario ${CAGETRACK_SCENARIO:-sea-trial} --realtime --log /results/vehicle/vehicle.csv
  sim-bridge:
    command: sim-bridge ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tcp/zenoh-router:7447 --trace /results/vehicle/sim-trace.csv --realtime
