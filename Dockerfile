# cadret retrieval service: CPU-only image (CPU torch 2.13.0, faiss-cpu), numeric non-root user.
#
# Normal Docker host (base image from a registry, CPU torch from the PyTorch CPU index):
#   docker build -t cadret:latest .          (or: docker compose up --build; see docs/DEPLOY.md)
# Hosts without registries for base images (the project's build machines):
#   scripts/container_check.sh   # builds localhost/cadret-base:bookworm from Debian packages
#   and passes --build-arg BASE_IMAGE=localhost/cadret-base:bookworm
#
# Every Python package, torch included, comes from requirements.lock: exact versions with their
# sha256 hashes (pip --require-hashes), so two builds install the same files; `make lock`
# refreshes it (docs/DEPLOY.md, "Lock file").
#
# Build arguments:
#   BASE_IMAGE       any Debian bookworm image with python3.11 and `python3 -m venv`
#   TORCH_INDEX_URL  where the locked torch CPU wheel is found (the PyTorch CPU wheel index)
#   TORCH_WHEEL_DIR  optional folder, visible during the build (podman build -v DIR:DIR:ro),
#                    holding the torch wheel; searched instead of TORCH_INDEX_URL
# Optional build secret `cacert` (a CA bundle for pip and npm, e.g. behind a TLS-inspecting proxy):
#   podman build --secret id=cacert,src=/etc/ssl/certs/ca-certificates.crt ...

ARG BASE_IMAGE=python:3.11-slim-bookworm

# ---------------------------------------------------------------- web: the pages' npm libraries
# three.js and swagger-ui-dist for /demo and /docs (service/web/package-lock.json), installed by
# npm here and served by the app: the image needs no CDN (and no node at run time)
FROM ${BASE_IMAGE} AS web
RUN set -eu; \
    apt-get update; \
    apt-get install -y --no-install-recommends nodejs npm ca-certificates; \
    rm -rf /var/lib/apt/lists/*
COPY service/web/package.json service/web/package-lock.json /web/
RUN --mount=type=secret,id=cacert \
    set -eu; \
    if [ -s /run/secrets/cacert ]; then export NODE_EXTRA_CA_CERTS=/run/secrets/cacert; fi; \
    cd /web && npm ci --ignore-scripts --no-audit --no-fund

# ---------------------------------------------------------------- build: the virtual env
FROM ${BASE_IMAGE} AS build

ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_WHEEL_DIR=

ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DEFAULT_TIMEOUT=180

RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

# torch first and alone (the largest layer), its locked version and hash taken from the lock;
# its dependencies come with the others (--no-deps: only what the lock names is installed)
COPY requirements.lock /src/requirements.lock
RUN --mount=type=secret,id=cacert \
    set -eu; \
    if [ -s /run/secrets/cacert ]; then export PIP_CERT=/run/secrets/cacert; fi; \
    if [ -n "$TORCH_WHEEL_DIR" ]; then set -- --find-links "$TORCH_WHEEL_DIR"; \
    else set -- --extra-index-url "$TORCH_INDEX_URL"; fi; \
    python -c "import re; t = open('/src/requirements.lock').read(); \
print(re.search(r'^torch==.*?(?=^\S|\Z)', t, re.M | re.S).group(0))" > /tmp/torch.txt; \
    cat /tmp/torch.txt; \
    pip install --require-hashes --no-deps --only-binary :all: "$@" -r /tmp/torch.txt

# every other dependency, exactly as locked (torch is already there and stays)
RUN --mount=type=secret,id=cacert \
    set -eu; \
    if [ -s /run/secrets/cacert ]; then export PIP_CERT=/run/secrets/cacert; fi; \
    if [ -n "$TORCH_WHEEL_DIR" ]; then set -- --find-links "$TORCH_WHEEL_DIR"; \
    else set -- --extra-index-url "$TORCH_INDEX_URL"; fi; \
    pip install --require-hashes --no-deps --only-binary :all: "$@" -r /src/requirements.lock; \
    pip check; \
    python -c "import torch; assert not torch.version.cuda, torch.version.cuda; print('torch', torch.__version__)"

# the project itself (.dockerignore keeps only the packages, pyproject.toml and README.md);
# torch's headers, CMake files, C++ test executables and protoc serve only C++ builds and
# torch's own tests (about 150 MB). The bytecode stays, compiled here: the service user
# cannot write it, and compiling torch, scipy and fastapi at every start costs seconds.
COPY . /src
# before the install: pyproject.toml's package-data takes the files /demo and /docs serve
COPY --from=web /web/node_modules /src/service/web/node_modules
RUN set -eu; \
    pip install --no-deps --no-build-isolation /src; \
    torch_dir="$(python -c 'import os, torch; print(os.path.dirname(torch.__file__))')"; \
    rm -rf "$torch_dir/include" "$torch_dir/share/cmake" "$torch_dir/test" \
           "$torch_dir"/bin/*Test "$torch_dir"/bin/test_* "$torch_dir"/bin/protoc*; \
    python -m compileall -q -j 0 /opt/venv/lib > /dev/null || true; \
    cadret --help > /dev/null

# ---------------------------------------------------------------- runtime
FROM ${BASE_IMAGE} AS runtime

LABEL org.opencontainers.image.title="cadret" \
      org.opencontainers.image.description="CAD retrieval for 3D scans: FAISS-backed HTTP service (CPU)" \
      org.opencontainers.image.licenses="MIT"

# a fixed uid/gid, so that volume ownership is predictable across hosts; USER names them by
# number, so that Kubernetes' runAsNonRoot can verify the image without reading /etc/passwd
RUN groupadd --gid 10001 cadret \
    && useradd --uid 10001 --gid cadret --home-dir /var/lib/cadret \
               --no-create-home --shell /usr/sbin/nologin cadret \
    && mkdir -p /var/lib/cadret \
    && chown cadret:cadret /var/lib/cadret

COPY --from=build /opt/venv /opt/venv
# the shipped checkpoint, inside the image (read-only for the service user)
COPY checkpoints/default /opt/cadret/checkpoints/default

# CADRET_CACHE_DIR holds the generated default database, the voxel and embedding caches and
# the persisted index: a volume, so that a restart is a warm start
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    CADRET_CHECKPOINT=/opt/cadret/checkpoints/default \
    CADRET_CACHE_DIR=/var/lib/cadret \
    CADRET_HOST=0.0.0.0 \
    CADRET_PORT=8000

VOLUME ["/var/lib/cadret"]
WORKDIR /var/lib/cadret
USER 10001:10001
EXPOSE 8000

# ready = an index is loaded; the first start generates the database and builds the index
# (minutes), hence the long start period; urllib raises on any non-2xx answer
HEALTHCHECK --interval=30s --timeout=5s --start-period=15m --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/health/ready' % os.environ.get('CADRET_PORT', '8000'), timeout=4)"]

CMD ["cadret", "serve"]
