# Scenario "gcs-restart" (on top of compose.yaml): the mission in real time (150 s on the wall
# clock) so it outlasts the ground station's absence; docker/e2e.sh --case gcs-restart stops
# the mission-runner container for 20 s mid-mission and starts it again. The vehicle must fly
# on by itself (its cage model predicts through the missing setpoints), the recording from
# before the stop must survive (a new flight-NN.tlog after the restart), and the ground
# station must pick the vehicle up again (checked by `cagetrack gcs check-restart`). CI flies
# docker/scenarios/gcs-restart.toml: a vehicle set to ride out the outage (FS_GCS_ENABLE =
# continue, FS_SP_PREDICT_S = 90 s); with the defaults it would surface, as the
# gcs-disconnect case shows.
# Commands are strings, as in compose.yaml: podman-compose 1.0.3 would append lists.
services:
  agent:
    command: agent --link zenoh:tcp/zenoh-router:7447 --scenario ${CAGETRACK_SCENARIO:-sea-trial} --realtime
  sim-bridge:
    command: sim-bridge ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tcp/zenoh-router:7447 --trace /results/vehicle/sim-trace.csv --realtime
