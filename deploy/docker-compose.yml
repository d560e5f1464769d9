# A local strata cluster: `deploy/build-images`, then
#   docker compose -f deploy/docker-compose.yml up -d      (docker-compose with Compose v1)
# and from the host: `strata run start configs/nav2d.toml`, `strata run watch 1`, ...
#
# The coordinator serves gRPC on 127.0.0.1:${STRATA_PORT:-50051} only, keeps its registry,
# logs and run directories in the named volume `data`, and launches each run's learner and
# actors as processes inside its container, which share its /dev/shm (shm_size) for
# iceoryx2. `docker compose down` stops every run with a checkpoint (SIGTERM); `down -v`
# also deletes the volume.
version: "3.8"

services:
  coordinator:
    image: ${STRATA_IMAGE:-strata:latest}
    command:
      - up
      - --listen=0.0.0.0:50051
      - --data-dir=/data
      - --actors=${STRATA_ACTORS:-2}
      # 0.0.0.0 is the container's own address and the port is published on the host's
      # loopback only. With STRATA_TOKEN set, every RPC needs it all the same (publish the
      # port further only then).
      - --allow-no-token
    environment:
      STRATA_TOKEN: ${STRATA_TOKEN:-}
    init: true
    restart: unless-stopped
    # The shared-memory pools of every live run: a few MB per actor at the default sizes.
    shm_size: 512m
    ports:
      - "127.0.0.1:${STRATA_PORT:-50051}:50051"
    volumes:
      - data:/data
    healthcheck:
      test: ["CMD", "/usr/local/bin/strata", "health", "--coordinator", "http://127.0.0.1:50051"]
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 5s
    # Learners checkpoint before they stop.
    stop_grace_period: 30s

volumes:
  data:
