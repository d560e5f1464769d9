# A local strata cluster: `deploy/build-images`, then
#   docker compose -f deploy/docker-compose.yml up -d --scale actor=4
# (`docker-compose` where Compose v1 is installed) and from the host:
#   strata run start configs/nav2d.toml --actors 4, strata run watch 1, ...
#
# A coordinator and long-lived workers, each in a container of its own: the coordinator
# (`strata up --workers`) forks nothing; every learner and actor of a run is a job that an
# idle worker of its role takes (`strata worker`). Scale the actors with --scale actor=N
# and ask runs for at most N actors (STRATA_ACTORS is the default a run gets); a spare worker
# of a role takes over the job of one whose container dies.
#
# The coordinator serves gRPC on 127.0.0.1:${STRATA_PORT:-50051} only (and its dashboard on
# 127.0.0.1:${STRATA_HTTP_PORT:-8080}); learners serve gRPC
# transition streams on the compose network for the actors that cannot reach their shared
# memory (the `remote-actor` service, like an actor on another host). Every container
# mounts the named volume `data` at /data (registry, logs, run directories and checkpoints:
# a learner resumes from what another wrote). Learners and actors exchange transitions and
# weights over iceoryx2 shared memory: they share /dev/shm and iceoryx2's root directory
# through two tmpfs volumes (alive while a container uses them), all as uid 10001, the
# image's user. `docker compose down` stops every run with a checkpoint; `down -v` also
# deletes the volumes.

x-strata: &strata
  image: ${STRATA_IMAGE:-strata:latest}
  environment:
    STRATA_TOKEN: ${STRATA_TOKEN:-}
    STRATA_LOG: ${STRATA_LOG:-warn}
  init: true
  restart: unless-stopped
  # Learners checkpoint before they stop.
  stop_grace_period: 30s

x-worker-volumes: &worker-volumes
  - data:/data
  - shm:/dev/shm
  - iceoryx2:/tmp/iceoryx2

services:
  coordinator:
    <<: *strata
    command:
      - up
      - --workers
      - --listen=0.0.0.0:50051
      - --data-dir=/data
      - --actors=${STRATA_ACTORS:-2}
      # The dashboard and /metrics: http://127.0.0.1:${STRATA_HTTP_PORT:-8080}/ on the host.
      - --http=0.0.0.0:8080
      # 0.0.0.0 is the container's own address on the compose network and the ports are
      # published on the host's loopback only. With STRATA_TOKEN set, every RPC and every
      # dashboard request needs it all the same (publish the ports further only then).
      - --allow-no-token
    ports:
      - "127.0.0.1:${STRATA_PORT:-50051}:50051"
      - "127.0.0.1:${STRATA_HTTP_PORT:-8080}:8080"
    volumes:
      - data:/data
    healthcheck:
      test: ["CMD", "/usr/local/bin/strata", "health", "--coordinator", "http://127.0.0.1:50051"]
      interval: 5s
      timeout: 5s
      retries: 5
      start_period: 5s

  learner:
    <<: *strata
    # Actors that cannot reach its shared memory stream to it over gRPC, on the compose
    # network (private: the port is published nowhere).
    command:
      - worker
      - --role=learner
      - --coordinator=http://coordinator:50051
      - --data-dir=/data
      - --transitions-listen=0.0.0.0:0
      - --allow-no-token
    depends_on: [coordinator]
    volumes: *worker-volumes

  actor:
    <<: *strata
    command: [worker, --role=actor, --coordinator=http://coordinator:50051, --data-dir=/data]
    depends_on: [coordinator]
    volumes: *worker-volumes
    # As many as a run gets by default (STRATA_ACTORS); --scale actor=N overrides it.
    scale: 2

  # Actors as on another host: no shared /dev/shm or iceoryx2 root, so they find themselves
  # in another shared-memory domain than the learner and stream over gRPC. Only with
  # `--profile remote` (docker-compose --profile remote up --scale remote-actor=2).
  remote-actor:
    <<: *strata
    command: [worker, --role=actor, --coordinator=http://coordinator:50051, --data-dir=/data]
    depends_on: [coordinator]
    profiles: [remote]
    volumes:
      - data:/data

volumes:
  data:
  # The shared-memory pools of every live run (a few MB per actor at the default sizes).
  shm:
    driver_opts:
      type: tmpfs
      device: tmpfs
      o: "size=${STRATA_SHM_SIZE:-512m},uid=10001,gid=10001,mode=0700"
  iceoryx2:
    driver_opts:
      type: tmpfs
      device: tmpfs
      o: "size=16m,uid=10001,gid=10001,mode=0700"
