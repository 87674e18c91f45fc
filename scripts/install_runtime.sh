#!/bin/sh
# The runtime stage of a rigloc image (Dockerfile): installs the Debian packages listed in FILE
# (made by scripts/runtime_packages.sh from the binaries), leaves no apt lists, .debs or logs in
# the layer, and adds the numeric non-root user the image runs as (10001:10001).
set -eu
[ $# -eq 1 ] && [ -f "$1" ] || { echo "usage: install_runtime.sh PACKAGE-LIST-FILE" >&2; exit 2; }
apt-get update -q
# shellcheck disable=SC2046
DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $(cat "$1")
apt-get clean
rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/log/apt /var/log/dpkg.log
useradd --system --uid 10001 --user-group --no-create-home rigloc
