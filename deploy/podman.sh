#!/usr/bin/env bash
# Builds rigloc's images with podman and checks them end to end, also on a machine that reaches
# Debian's apt mirror but no container registry. Needs podman (and debootstrap for `base`) and
# nothing built on the host: the client and tools run from their own image.
#
#   deploy/podman.sh base              debian:12 and :12-slim made locally with debootstrap (from
#                                      $RIGLOC_DEBIAN_MIRROR, default deb.debian.org), cleaned as
#                                      Debian's own images are, when they are not present
#   deploy/podman.sh build [TAG]       the Dockerfile from a clean clone of HEAD: the server image
#                                      TAG (default rigloc:dev) and the tools image (rigloc-tools:dev);
#                                      deploy/Containerfile.infra: rigloc-proxy:dev, rigloc-redis:dev
#   deploy/podman.sh smoke MAP QUERY [TAG]
#                                      runs the server image as deployed: TLS with a certificate
#                                      made here (openssl), tokens made with `rigloc token new`,
#                                      metrics on, MAP mounted read-only, ports other than the
#                                      entrypoint's. Checks the HEALTHCHECK, health from the host
#                                      over TLS, that a call without a token is refused, replays
#                                      the QUERY folder with a vehicle token, reads the metrics,
#                                      reloads the map (ReloadMap with the operator token, then
#                                      SIGHUP), stops the container (SIGTERM) and shows that it
#                                      shut down cleanly
#
# RIGLOC_PODMAN (default "podman") and RIGLOC_RUN_FLAGS (extra `podman run` flags) adapt it to
# restricted hosts; e.g. where containers may not raise rlimits and cgroups are v1:
#   RIGLOC_PODMAN="podman --cgroup-manager cgroupfs" \
#   RIGLOC_RUN_FLAGS="--runtime runc --ulimit nofile=16384:16384 --ulimit nproc=4096:4096" deploy/podman.sh smoke ...
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
read -r -a podman <<< "${RIGLOC_PODMAN:-podman}"
read -r -a run_flags <<< "${RIGLOC_RUN_FLAGS:-}"

usage() { sed -n '2,26p' "$0" >&2; exit 2; }
# The images that go with a server image: rigloc:dev -> rigloc-tools:dev (PART tools), etc.
companion_tag() {  # server tag, part
  local name="${1%:*}" version="${1##*:}"
  [ "$name" != "$1" ] || version=latest
  echo "${name}-$2:${version}"
}
tools_tag_of() { companion_tag "$1" tools; }

case "${1:-}" in
  base)
    if "${podman[@]}" image exists docker.io/library/debian:12 &&
       "${podman[@]}" image exists docker.io/library/debian:12-slim; then
      echo "podman.sh: docker.io/library/debian:12 and :12-slim are present"
      exit 0
    fi
    command -v debootstrap >/dev/null || { echo "podman.sh: needs debootstrap (apt-get install debootstrap)" >&2; exit 1; }
    root="$(mktemp -d /var/tmp/rigloc-bookworm.XXXXXX)"
    trap 'rm -rf "$root"' EXIT
    mirror="${RIGLOC_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
    echo "podman.sh: debootstrap bookworm from $mirror into $root"
    debootstrap --variant=minbase bookworm "$root" "$mirror"
    # What Debian's own images do: security updates in the sources, no downloaded .debs or apt
    # lists in the layer, and apt removing its .debs after every install.
    printf 'deb %s bookworm main\ndeb %s bookworm-updates main\ndeb http://deb.debian.org/debian-security bookworm-security main\n' \
      "$mirror" "$mirror" > "$root/etc/apt/sources.list"
    cat > "$root/etc/apt/apt.conf.d/docker-clean" <<'CLEAN'
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
APT::Update::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
Dir::Cache::pkgcache ""; Dir::Cache::srcpkgcache "";
CLEAN
    printf 'Acquire::Languages "none";\n' > "$root/etc/apt/apt.conf.d/docker-no-languages"
    printf 'APT::Install-Recommends "false";\n' > "$root/etc/apt/apt.conf.d/docker-no-recommends"
    clean_root() {
      rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/cache/apt/*.bin "$root"/var/lib/apt/lists/* \
             "$root"/var/log/* "$root"/tmp/* "$root"/var/tmp/*
    }
    clean_root
    "${podman[@]}" image exists docker.io/library/debian:12 ||
      tar -C "$root" -c . | "${podman[@]}" import --change 'CMD ["/bin/bash"]' - docker.io/library/debian:12
    # The slim variant, as Debian's: no documentation, manuals or translations, now or later.
    cat > "$root/etc/dpkg/dpkg.cfg.d/docker" <<'SLIM'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
path-exclude /usr/share/lintian/*
SLIM
    find "$root/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
    find "$root/usr/share/doc" -mindepth 1 -type d -empty -delete
    rm -rf "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/usr/share/lintian/*
    find "$root/usr/share/locale" -mindepth 1 -maxdepth 1 -not -name locale.alias -exec rm -rf {} +
    "${podman[@]}" image exists docker.io/library/debian:12-slim ||
      tar -C "$root" -c . | "${podman[@]}" import --change 'CMD ["/bin/bash"]' - docker.io/library/debian:12-slim
    "${podman[@]}" images --filter reference=docker.io/library/debian
    ;;
  build)
    tag="${2:-rigloc:dev}"
    tools_tag="$(tools_tag_of "$tag")"
    src="$(mktemp -d /var/tmp/rigloc-src.XXXXXX)"
    trap 'rm -rf "$src"' EXIT
    git clone -q . "$src"
    echo "podman.sh: building $tag and $tools_tag from $(git rev-parse --short HEAD)"
    # chroot isolation and the host network: RUN steps need no OCI runtime or container network.
    # The docker format keeps the HEALTHCHECK (OCI has none).
    build=("${podman[@]}" build --format docker --isolation chroot --network host)
    time "${build[@]}" --target tools -t "$tools_tag" "$src"
    time "${build[@]}" --target server -t "$tag" "$src"
    for part in proxy redis; do
      "${build[@]}" -f "$src/deploy/Containerfile.infra" --target "$part" -t "$(companion_tag "$tag" "$part")" "$src"
    done
    "${podman[@]}" images --filter "reference=${tag%%:*}*"
    echo "healthcheck of $tag: $("${podman[@]}" image inspect "$tag" --format '{{json .HealthCheck}}')"
    echo "user of $tag: $("${podman[@]}" inspect "$tag" --format '{{.Config.User}}')"
    ;;
  smoke)
    [ $# -ge 3 ] || usage
    map="$(realpath "$2")"; query="$(realpath "$3")"; tag="${4:-rigloc:dev}"
    tools_tag="$(tools_tag_of "$tag")"
    [ -f "$map" ] || { echo "podman.sh: map '$2' is not a file" >&2; exit 2; }
    [ -f "$query/frames.bin" ] || { echo "podman.sh: '$3' is not a query folder (no frames.bin)" >&2; exit 2; }
    for image in "$tag" "$tools_tag"; do
      "${podman[@]}" image exists "$image" || { echo "podman.sh: no image $image: run deploy/podman.sh build first" >&2; exit 1; }
    done
    name="rigloc-smoke-$$"
    port="${RIGLOC_SMOKE_PORT:-50071}"
    hport="${RIGLOC_SMOKE_HEALTH_PORT:-50073}"
    mport="${RIGLOC_SMOKE_METRICS_PORT:-50072}"
    out="$(mktemp -d)"
    trap '"${podman[@]}" rm -f "$name" >/dev/null 2>&1 || true' EXIT
    # The client and the tool run from the tools image, as the host's user, on the host network.
    tool() { "${podman[@]}" run --rm --network host --user "$(id -u):$(id -g)" "${run_flags[@]}" \
               -v "$out":"$out" -v "$query":"$query":ro --entrypoint "$1" "$tools_tag" "${@:2}"; }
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
    tool rigloc token new --file "$secrets/tokens" --vehicles car-1 --role vehicle > "$out/vehicle.token"
    tool rigloc token new --file "$secrets/tokens" --vehicles '*' --role operator > "$out/operator.token"
    chmod 0644 "$secrets/tokens"
    # The map folder is copied: the reload below replaces the served file.
    maps="$out/maps"; mkdir -p "$maps"; cp "$map" "$maps/map.rlm"; cp "$map" "$maps/next.rlm"
    chmod -R a+rX "$out"
    # Ports given again override the entrypoint's (the HEALTHCHECK follows: --health-file).
    "${podman[@]}" run -d --name "$name" --network host "${run_flags[@]}" \
      -v "$maps":/maps:ro -v "$secrets":/etc/rigloc:ro "$tag" --map /maps/map.rlm \
      --listen "127.0.0.1:$port" --health-listen "127.0.0.1:$hport" --tls-cert /etc/rigloc/tls.crt \
      --tls-key /etc/rigloc/tls.key --tokens /etc/rigloc/tokens --metrics-listen "127.0.0.1:$mport" >/dev/null
    tls=(--server "127.0.0.1:$port" --tls-ca "$secrets/ca.crt")
    for _ in $(seq 1 120); do
      "${podman[@]}" exec "$name" rigloc-health >/dev/null 2>&1 && break
      sleep 1
    done
    echo "image: $("${podman[@]}" image inspect "$tag" --format '{{.Size}}' | awk '{printf "%.0f MB", $1/1e6}'), user $("${podman[@]}" exec "$name" id -u)"
    echo "HEALTHCHECK (rigloc-health in the container): $("${podman[@]}" exec "$name" rigloc-health)"
    echo "podman healthcheck run: $("${podman[@]}" healthcheck run "$name" 2>&1 && echo healthy)"
    echo "health from the host over TLS: $(tool rigloc-client health "${tls[@]}" --timeout 5)"
    echo "without a token: $(tool rigloc-client map-info "${tls[@]}" 2>&1 | tail -1)"
    tool rigloc-client replay "${tls[@]}" --token-file "$out/vehicle.token" --query "$query" \
      --out-poses "$out/poses.tum" --out-stats "$out/stats.csv" | tail -1
    tool rigloc eval --groundtruth "$query/groundtruth.txt" --estimate "$out/poses.tum" \
      --stats "$out/stats.csv" --name container --out-dir "$out" | head -2
    echo "metrics:"
    exec 3<>"/dev/tcp/127.0.0.1/$mport"
    printf 'GET /metrics HTTP/1.0\r\n\r\n' >&3
    grep -E '^rigloc_(rpc_calls_total|map_info)' <&3 | head -5
    exec 3>&-
    echo "ReloadMap: $(tool rigloc-client reload "${tls[@]}" --token-file "$out/operator.token" --map-file next.rlm)"
    echo "ReloadMap as a vehicle: $(tool rigloc-client reload "${tls[@]}" --token-file "$out/vehicle.token" 2>&1 | tail -1)"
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
