# The tmaze image: `coordinator` and `worker` (docker-compose.yml runs both from it).
#   docker build -t tmaze:0.1.0 .
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/var/cache/tmaze/numba

# the project, installed as the README's set-up does (`pip install .`, without the test
# extra); the sources are removed afterwards so that only the installed copy is imported
WORKDIR /src
COPY pyproject.toml ./
COPY common ./common
COPY coordinator ./coordinator
COPY worker ./worker
RUN pip install . && cd / && rm -rf /src

# the working directory: relative paths in deploy/*.json5 resolve from here
WORKDIR /app
# example configurations (no certificates or passwords: .dockerignore keeps them out;
# mount them at run time, see docs/DEPLOY.md)
COPY deploy ./deploy

# an unprivileged user owning the run directory and numba's on-disk cache
RUN useradd --create-home --uid 1000 tmaze \
    && mkdir -p /runs "$NUMBA_CACHE_DIR" \
    && chown tmaze /runs "$NUMBA_CACHE_DIR"
USER tmaze

# compile the kernels once, into the cache, so containers start serving at once
RUN python -c "from common.model.warmup import warm_kernel; warm_kernel()"

VOLUME ["/runs"]
CMD ["worker", "--help"]
