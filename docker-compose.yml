# One Zenoh router, one coordinator, N workers (docs/DEPLOY.md):
#   docker compose up -d --build --scale worker=4
#   docker compose logs -f coordinator
# Settings: environment variables (below, or in a .env file next to this one) and
# deploy/run.toml.  Results: the named volume `runs` (tmaze_runs), mounted at /runs.
name: tmaze

services:
  zenohd:
    image: eclipse/zenoh:1.9.0  # pinned: the router's version is part of the deployment
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    working_dir: /
    volumes:
      - ./deploy/zenohd.json5:/etc/zenoh/zenohd.json5:ro
    ports:
      - "${ZENOH_PORT:-7447}:7447"  # workers on other machines connect here
    restart: unless-stopped

  coordinator:
    build: .
    image: tmaze:0.1.0
    init: true
    depends_on:
      - zenohd
    command: ["sh", "/app/deploy/with-env.sh", "coordinator", "run", "--workers", "0", "--connect", "tcp/zenohd:7447", "--out", "/runs"]
    environment:
      RUN_CONFIG: ${RUN_CONFIG-/config/run.toml}
      RUN_NAME: ${RUN_NAME:-}
      RUN_SEED: ${RUN_SEED:-}
      GENERATIONS: ${GENERATIONS:-}
      POPULATION: ${POPULATION:-}
      ELITES: ${ELITES:-}
      MUTATION: ${MUTATION:-}
      TRIALS: ${TRIALS:-}
      MAZE: ${MAZE:-}
      RESUME: ${RESUME:-}
      ZENOH_CONFIG: ${ZENOH_CONFIG:-}
    volumes:
      - runs:/runs
      - ./deploy/run.toml:/config/run.toml:ro
    restart: "no"

  worker:
    build: .
    image: tmaze:0.1.0
    init: true
    depends_on:
      - zenohd
    command: ["worker", "--connect", "tcp/zenohd:7447", "--jobs", "${WORKER_JOBS:-1}"]
    restart: unless-stopped

volumes:
  runs:
