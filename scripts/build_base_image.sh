#!/usr/bin/env bash
# Builds the local base image the Dockerfile starts from (default name
# localhost/cadret-base:bookworm) out of Debian packages, for hosts where no registry
# serves base images: debootstrap a minimal bookworm with python3.11, then `podman import`.
#
# On a host that can pull images this is not needed: build the Dockerfile with
#   --build-arg BASE_IMAGE=python:3.11-slim-bookworm
#
# Environment (all optional):
#   BASE_IMAGE     image name to create            (localhost/cadret-base:bookworm)
#   DEBIAN_MIRROR  bookworm mirror for debootstrap (http://deb.debian.org/debian)
#   WORK_DIR       scratch folder for the root fs  (a fresh mktemp -d, removed afterwards)
#   PODMAN         podman command line             (podman)
# Needs root (debootstrap), debootstrap and podman.
set -euo pipefail

BASE_IMAGE="${BASE_IMAGE:-localhost/cadret-base:bookworm}"
DEBIAN_MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
PODMAN="${PODMAN:-podman}"
# python3-venv: the build stage makes a venv; libgomp1/libstdc++6: torch and faiss load them
PACKAGES="python3,python3-venv,ca-certificates,libgomp1,libstdc++6"

# PODMAN may carry options (container_check.sh passes its runtime and cgroup manager): the
# program is its first word
read -r -a podman_cmd <<< "$PODMAN"
for tool in debootstrap "${podman_cmd[0]}"; do
    command -v -- "$tool" >/dev/null || { echo "build_base_image: '$tool' not found" >&2; exit 1; }
done

own_work=0
if [[ -z "${WORK_DIR:-}" ]]; then
    WORK_DIR="$(mktemp -d /tmp/cadret-base.XXXXXX)"
    own_work=1
fi
rootfs="$WORK_DIR/rootfs"
cleanup() { if [[ $own_work == 1 ]]; then rm -rf "$WORK_DIR"; fi; }
trap cleanup EXIT

echo "build_base_image: debootstrap bookworm (minbase + $PACKAGES) into $rootfs"
rm -rf "$rootfs"
debootstrap --variant=minbase --include="$PACKAGES" bookworm "$rootfs" "$DEBIAN_MIRROR"

# an image needs no package lists, apt caches, docs or man pages
chroot "$rootfs" apt-get clean
rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/*.bin \
       "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* \
       "$rootfs"/var/log/*.log "$rootfs"/var/log/apt/* "$rootfs"/tmp/*
# the same answer as the official python image to `python3`; `python` too, like python:3.11-slim
ln -sf python3 "$rootfs/usr/bin/python"

echo "build_base_image: importing as $BASE_IMAGE"
tar --numeric-owner -C "$rootfs" -c . | $PODMAN import \
    --change 'ENV LANG=C.UTF-8' \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["python3"]' \
    --message "debootstrap minbase bookworm + $PACKAGES from $DEBIAN_MIRROR" \
    - "$BASE_IMAGE"
$PODMAN image inspect --format '{{.Id}} {{.Size}}' "$BASE_IMAGE"
