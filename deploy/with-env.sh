#!/bin/sh
# Run a `coordinator run` command with settings from environment variables added as flags
# (docker-compose.yml).  A variable that is unset or empty adds nothing, so run.toml (RUN_CONFIG)
# and the defaults decide; a flag beats run.toml.
#   RUN_CONFIG    --config       run.toml file            RUN_NAME     --name
#   RUN_SEED      --seed                                  GENERATIONS  --generations
#   POPULATION    --population                            ELITES       --elites
#   MUTATION      --mutation                              TRIALS       --trials
#   MAZE          --maze         maze file                RESUME       --resume   run dir
#   ZENOH_CONFIG  --zenoh-config Zenoh JSON5 file (TLS, user/password)
#   sh deploy/with-env.sh coordinator run --workers 0 --connect tcp/zenohd:7447 --out /runs
set -eu
[ -z "${RUN_CONFIG:-}" ] || set -- "$@" --config "$RUN_CONFIG"
[ -z "${RUN_NAME:-}" ] || set -- "$@" --name "$RUN_NAME"
[ -z "${RUN_SEED:-}" ] || set -- "$@" --seed "$RUN_SEED"
[ -z "${GENERATIONS:-}" ] || set -- "$@" --generations "$GENERATIONS"
[ -z "${POPULATION:-}" ] || set -- "$@" --population "$POPULATION"
[ -z "${ELITES:-}" ] || set -- "$@" --elites "$ELITES"
[ -z "${MUTATION:-}" ] || set -- "$@" --mutation "$MUTATION"
[ -z "${TRIALS:-}" ] || set -- "$@" --trials "$TRIALS"
[ -z "${MAZE:-}" ] || set -- "$@" --maze "$MAZE"
[ -z "${RESUME:-}" ] || set -- "$@" --resume "$RESUME"
[ -z "${ZENOH_CONFIG:-}" ] || set -- "$@" --zenoh-config "$ZENOH_CONFIG"
exec "$@"
