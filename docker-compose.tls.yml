# TLS (mutual) and access control for the Compose deployment (docs/DEPLOY.md), on top of
# docker-compose.yml.  Make the certificates first:
#   sh deploy/tls/make-certs.sh deploy/tls/certs zenohd localhost 127.0.0.1 YOUR-HOST-NAME
#   docker compose -f docker-compose.yml -f docker-compose.tls.yml up -d --build --scale worker=4
# Paths in deploy/tls/*.json5 are relative: the router resolves them from / and the
# coordinator and workers from /app, where deploy/tls/certs is mounted.
services:
  zenohd:
    working_dir: /
    volumes:
      - ./deploy/tls/router.json5:/etc/zenoh/zenohd.json5:ro
      - ./deploy/tls/certs:/deploy/tls/certs:ro

  coordinator:
    command: ["sh", "/app/deploy/with-env.sh", "coordinator", "run", "--workers", "0", "--connect", "tls/zenohd:7447", "--out", "/runs", "--zenoh-config", "deploy/tls/coordinator.json5"]
    volumes:
      - ./deploy/tls/certs:/app/deploy/tls/certs:ro

  worker:
    command: ["worker", "--connect", "tls/zenohd:7447", "--jobs", "${WORKER_JOBS:-1}", "--zenoh-config", "deploy/tls/worker.json5"]
    volumes:
      - ./deploy/tls/certs:/app/deploy/tls/certs:ro
