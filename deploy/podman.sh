#!/usr/bin/env bash
# Builds the rigloc-server image with podman and checks it end to end, also on a machine that
# reaches Debian's apt mirror but no container registry.
#
#   deploy/podman.sh base              debian:12 (and :12-slim) from deb.debian.org via debootstrap,
#                                      when no such image is present
#   deploy/podman.sh build [TAG]       the Dockerfile from a clean clone of HEAD (default rigloc:dev)
#   deploy/podman.sh smoke MAP QUERY [TAG]
#                                      runs the image as deployed: TLS with a certificate made
#                                      here (openssl), tokens made with `rigloc token new`,
#                                      metrics on; MAP mounted read-only. Checks health from the
#                                      host and from inside (over TLS), that a call without a
#                                      token is refused, replays the QUERY folder with a vehicle
#                                      token, reads the metrics, reloads the map (ReloadMap with
#                                      the operator token, then SIGHUP), stops the container
#                                      (SIGTERM) and shows that it shut down cleanly
#
# RIGLOC_PODMAN (default "podman") and RIGLOC_RUN_FLAGS (extra `podman run` flags) adapt it to
# restricted hosts; e.g. where containers may not raise rlimits and cgroups are v1:
#   RIGLOC_PODMAN="podman --cgroup-manager cgroupfs" \
#   RIGLOC_RUN_FLAGS="--runtime runc --ulimit nofile=4096:4096 --ulimit nproc=4096:4096" deploy/podman.sh smoke ...
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
read -r -a podman <<< "${RIGLOC_PODMAN:-podman}"
read -r -a run_flags <<< "${RIGLOC_RUN_FLAGS:-}"

usage() { sed -n '2,20p' "$0" >&2; exit 2; }

case "${1:-}" in
  base)
    if "${podman[@]}" image exists docker.io/library/debian:12; then
      echo "podman.sh: docker.io/library/debian:12 is present"
      exit 0
    fi
    command -v debootstrap >/dev/null || { echo "podman.sh: needs debootstrap (apt-get install debootstrap)" >&2; exit 1; }
    root="$(mktemp -d /var/tmp/rigloc-bookworm.XXXXXX)"
    trap 'rm -rf "$root"' EXIT
    echo "podman.sh: debootstrap bookworm into $root"
    debootstrap --variant=minbase bookworm "$root" http://deb.debian.org/debian
    tar -C "$root" -c . | "${podman[@]}" import --change 'CMD ["/bin/bash"]' - docker.io/library/debian:12
    "${podman[@]}" tag docker.io/library/debian:12 docker.io/library/debian:12-slim
    ;;
  build)
    tag="${2:-rigloc:dev}"
    src="$(mktemp -d /var/tmp/rigloc-src.XXXXXX)"
    trap 'rm -rf "$src"' EXIT
    git clone -q . "$src"
    echo "podman.sh: building $tag from $(git rev-parse --short HEAD)"
    # chroot isolation and the host network: RUN steps need no OCI runtime or container network.
    time "${podman[@]}" build --isolation chroot --network host -t "$tag" "$src"
    "${podman[@]}" images "$tag"
    ;;
  smoke)
    [ $# -ge 3 ] || usage
    map="$(realpath "$2")"; query="$(realpath "$3")"; tag="${4:-rigloc:dev}"
    [ -f "$map" ] || { echo "podman.sh: map '$2' is not a file" >&2; exit 2; }
    [ -f "$query/frames.bin" ] || { echo "podman.sh: '$3' is not a query folder (no frames.bin)" >&2; exit 2; }
    bin="${RIGLOC_BUILD_DIR:-build}"
    [ -x "$bin/client/rigloc-client" ] || { echo "podman.sh: build the client first ($bin/client/rigloc-client)" >&2; exit 1; }
    name="rigloc-smoke-$$"
    port="${RIGLOC_SMOKE_PORT:-50071}"
    mport="${RIGLOC_SMOKE_METRICS_PORT:-50072}"
    out="$(mktemp -d)"
    trap '"${podman[@]}" rm -f "$name" >/dev/null 2>&1 || true' EXIT
    # TLS material and credentials, made here (never committed).
    secrets="$out/secrets"; mkdir -p "$secrets"
    key="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
    (cd "$secrets" && set -e
     openssl req -x509 $key -keyout ca.key -out ca.crt -days 2 -subj /CN=rigloc-smoke-ca 2>/dev/null
     openssl req $key -keyout tls.key -out tls.csr -subj /CN=rigloc.fleet.example 2>/dev/null
     printf 'subjectAltName=DNS:rigloc.fleet.example,IP:127.0.0.1\n' > tls.ext
     openssl x509 -req -in tls.csr -CA ca.crt -CAkey ca.key -CAcreateserial -out tls.crt -days 2 \
       -extfile tls.ext 2>/dev/null
     chmod 0644 tls.key)  # the container's user reads it from the mounted folder
    "$bin/tools/rigloc/rigloc" token new --file "$secrets/tokens" --vehicles car-1 --role vehicle > "$out/vehicle.token"
    "$bin/tools/rigloc/rigloc" token new --file "$secrets/tokens" --vehicles '*' --role operator > "$out/operator.token"
    chmod 0644 "$secrets/tokens"
    # The map folder is copied: the reload below replaces the served file.
    maps="$out/maps"; mkdir -p "$maps"; cp "$map" "$maps/map.rlm"; cp "$map" "$maps/next.rlm"
    "${podman[@]}" run -d --name "$name" --network host "${run_flags[@]}" \
      -v "$maps":/maps:ro -v "$secrets":/etc/rigloc:ro "$tag" --map /maps/map.rlm \
      --listen "127.0.0.1:$port" --tls-cert /etc/rigloc/tls.crt --tls-key /etc/rigloc/tls.key \
      --tokens /etc/rigloc/tokens --metrics-listen "127.0.0.1:$mport" >/dev/null
    tls=(--server "127.0.0.1:$port" --tls-ca "$secrets/ca.crt")
    for _ in $(seq 1 120); do
      "$bin/client/rigloc-client" health "${tls[@]}" --timeout 1 >/dev/null 2>&1 && break
      sleep 1
    done
    echo "health from the host (TLS):   $("$bin/client/rigloc-client" health "${tls[@]}" --timeout 5)"
    echo "health inside (the probe's command): $("${podman[@]}" exec "$name" rigloc-client health \
      --server "127.0.0.1:$port" --timeout 2 --tls-ca /etc/rigloc/ca.crt --tls-server-name rigloc.fleet.example)"
    echo "without a token: $("$bin/client/rigloc-client" map-info "${tls[@]}" 2>&1 | tail -1)"
    "$bin/client/rigloc-client" replay "${tls[@]}" --token-file "$out/vehicle.token" --query "$query" \
      --out-poses "$out/poses.tum" --out-stats "$out/stats.csv" | tail -1
    "$bin/tools/rigloc/rigloc" eval --groundtruth "$query/groundtruth.txt" --estimate "$out/poses.tum" \
      --stats "$out/stats.csv" --name container --out-dir "$out" | head -2
    echo "metrics:"
    exec 3<>"/dev/tcp/127.0.0.1/$mport"
    printf 'GET /metrics HTTP/1.0\r\n\r\n' >&3
    grep -E '^rigloc_(rpc_calls_total|map_info)' <&3 | head -5
    exec 3>&-
    echo "ReloadMap: $("$bin/client/rigloc-client" reload "${tls[@]}" --token-file "$out/operator.token" --map-file next.rlm)"
    echo "ReloadMap as a vehicle: $("$bin/client/rigloc-client" reload "${tls[@]}" --token-file "$out/vehicle.token" 2>&1 | tail -1)"
    "${podman[@]}" kill --signal HUP "$name" >/dev/null
    sleep 2
    echo "after SIGHUP (file unchanged): $("${podman[@]}" logs "$name" 2>&1 | grep -E 'SIGHUP|unchanged' | tail -2 | tr '\n' ' ')"
    "${podman[@]}" stop -t 30 "$name" >/dev/null
    echo "container log (last lines):"
    "${podman[@]}" logs "$name" 2>&1 | tail -4
    echo "exit code: $("${podman[@]}" inspect "$name" --format '{{.State.ExitCode}}')"
    ;;
  *) usage ;;
esac
