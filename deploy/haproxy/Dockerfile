# HAProxy for the compose `replicas` profile, from Debian bookworm's package (HAProxy 2.6), for
# hosts where no registry serves the official haproxy image (docker-compose.yml uses
# haproxy:2.8-alpine otherwise; haproxy.cfg works with both). scripts/replicas_check.sh builds it as
#   podman build --build-arg BASE_IMAGE=localhost/cadret-base:bookworm -t localhost/cadret-haproxy:bookworm deploy/haproxy
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
# wget: the compose health check (busybox wget in the alpine image)
RUN set -eu; \
    apt-get update; \
    apt-get install -y --no-install-recommends haproxy wget; \
    rm -rf /var/lib/apt/lists/*; \
    mkdir -p /usr/local/etc/haproxy
EXPOSE 8080
# the official image's configuration path, in the foreground (-db), as the package's user
USER haproxy
CMD ["haproxy", "-db", "-f", "/usr/local/etc/haproxy/haproxy.cfg"]
