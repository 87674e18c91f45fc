#!/usr/bin/env bash
# Installs rigloc's build and run dependencies from Debian 12 packages. Idempotent: packages that
# are already installed are left alone, and apt is not touched when nothing is missing.
set -euo pipefail

# --no-colmap: without COLMAP (the real-image mapping path and its test) and Prometheus (the
# metrics test's scraper), e.g. in the container image's build stage, which builds only the
# server, client and CLI.
PACKAGES=(
  build-essential cmake pkg-config
  zlib1g-dev libeigen3-dev libopencv-dev libceres-dev libopengv-dev libflann-dev libspdlog-dev
  libprotobuf-dev protobuf-compiler libgrpc++-dev protobuf-compiler-grpc
  libsqlite3-dev sqlite3 libgtest-dev libgmock-dev libbenchmark-dev libssl-dev openssl
  prometheus-cpp-dev libgeographiclib-dev libcli11-dev libtbb-dev libcairo2-dev libhiredis-dev
)
case "${1:-}" in
  # prometheus: the metrics test scrapes with it; redis-server and haproxy: the session store
  # and proxy tests; python3-yaml: the Kubernetes manifests' check (deploy/kube.sh check).
  "") PACKAGES+=(colmap prometheus redis-server haproxy python3 python3-yaml) ;;
  --no-colmap) ;;
  *) echo "install_deps: unknown option '$1' (expected nothing or --no-colmap)" >&2; exit 2 ;;
esac

missing=()
for package in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$package")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install_deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || { echo "install_deps: need root or sudo to install: ${missing[*]}" >&2; exit 1; }
  SUDO="sudo"
fi
echo "install_deps: installing ${missing[*]}"
$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
