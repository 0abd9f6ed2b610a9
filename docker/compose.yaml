# A Tandem team on one host: map-server hub, one drone, one walker, on a network that
# stands in for the WLAN. TANDEM_EPOCH (UNIX seconds) gives all three one simulated time;
# docker/run-team.sh sets it. Faults: docker/faults.sh.
version: "3.7"
x-common: &common
  image: ${TANDEM_IMAGE:-tandem:local}
  networks: [wlan]
  cap_add: [NET_ADMIN]
services:
  map-server:
    <<: *common
    entrypoint: ["/usr/local/bin/map-server"]
    command: ["--listen", "tcp/0.0.0.0:7447", "--team", "demo", "--scenario", "${TANDEM_SCENARIO:-scaffold}",
              "--seed", "${TANDEM_SEED:-1}", "--rate", "${TANDEM_RATE:-5}", "--epoch-unix-s", "${TANDEM_EPOCH:?set TANDEM_EPOCH}",
              "--db", "/data/map.redb"]
    volumes: ["server-data:/data"]
  drone:
    <<: *common
    entrypoint: ["/usr/local/bin/drone-agent"]
    command: ["--connect", "tcp/map-server:7447", "--team", "demo", "--robot", "drone1", "--scenario", "${TANDEM_SCENARIO:-scaffold}",
              "--seed", "${TANDEM_SEED:-1}", "--rate", "${TANDEM_RATE:-5}", "--epoch-unix-s", "${TANDEM_EPOCH:?set TANDEM_EPOCH}",
              "--outbox", "/state/outbox.redb"]
    volumes: ["drone-state:/state"]
    depends_on: [map-server]
  walker:
    <<: *common
    entrypoint: ["/usr/local/bin/walker-agent"]
    command: ["--connect", "tcp/map-server:7447", "--team", "demo", "--robot", "walker1", "--scenario", "${TANDEM_SCENARIO:-scaffold}",
              "--seed", "${TANDEM_SEED:-1}", "--mode", "${TANDEM_MODE:-concurrent}", "--rate", "${TANDEM_RATE:-5}",
              "--epoch-unix-s", "${TANDEM_EPOCH:?set TANDEM_EPOCH}", "--out", "/out",
              "--outbox", "/state/outbox.redb"]
    volumes: ["${TANDEM_OUT:-./out}:/out", "walker-state:/state"]
    depends_on: [map-server]
networks:
  wlan: {}
volumes:
  server-data: {}
  drone-state: {}
  walker-state: {}
