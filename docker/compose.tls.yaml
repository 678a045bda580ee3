# Scenario "tls" (on top of compose.yaml): the same lockstep mission with the Zenoh router on
# TLS, mutual authentication and access control (docs/zenoh-router-tls.json5; docs/security.md).
# Every process is a TLS client of the router with its own role's certificate; the router
# lets each role publish and subscribe only its own key expressions.
#
# Certificates: made at run time, never committed. docker/e2e.sh --case tls makes them with
# the image itself into a temporary folder (removed at teardown):
#
#   cagetrack certs $CAGETRACK_CERTS --names router,vehicle,gcs,sim,injector --host zenoh-router
#
# and each container gets only its own role's folder, read-only at /certs
# (CAGETRACK_ZENOH_CERTS=/certs): the private keys of the others are not in it. The router's
# certificate names "zenoh-router", the host name the clients connect to and check.
#
# Commands are strings, as in compose.yaml: podman-compose 1.0.3 would append lists.
services:
  zenoh-router:
    command: router --config /etc/cagetrack/zenoh-router-tls.json5
    environment:
      CAGETRACK_ZENOH_CERTS: /certs
    volumes:
      - ../docs/zenoh-router-tls.json5:/etc/cagetrack/zenoh-router-tls.json5:ro
      - ${CAGETRACK_CERTS:-./certs}/router:/certs:ro
  mission-runner:
    command: gcs fly ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tls/zenoh-router:7447?listen=0 --out /results/mission --ready-file /tmp/gcs-ready --timeout ${CAGETRACK_MISSION_TIMEOUT:-600} --peer-timeout ${CAGETRACK_GCS_PEER_TIMEOUT:-10}
    environment:
      CAGETRACK_ZENOH_CERTS: /certs
    volumes:
      - ${CAGETRACK_CERTS:-./certs}/gcs:/certs:ro
  agent:
    command: agent --link zenoh:tls/zenoh-router:7447 --scenario ${CAGETRACK_SCENARIO:-sea-trial}
    environment:
      CAGETRACK_ZENOH_CERTS: /certs
    volumes:
      - ${CAGETRACK_CERTS:-./certs}/vehicle:/certs:ro
  sim-bridge:
    command: sim-bridge ${CAGETRACK_SCENARIO:-sea-trial} --link zenoh:tls/zenoh-router:7447 --trace /results/vehicle/sim-trace.csv
    environment:
      CAGETRACK_ZENOH_CERTS: /certs
    volumes:
      - ${CAGETRACK_CERTS:-./certs}/sim:/certs:ro
