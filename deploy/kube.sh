#!/usr/bin/env bash
# The Kubernetes manifests (deploy/kubernetes.yaml, deploy/kustomization.yaml) off a cluster:
#
#   deploy/kube.sh secrets DIR     makes what the manifests take from Secrets, never committed:
#                                  a CA and a certificate for rigloc.fleet.example (openssl), the
#                                  tokens file with an operator token and a vehicle token for
#                                  $RIGLOC_VEHICLES (default car-1; `rigloc token new`), a Redis
#                                  password (and redis.conf requiring it); and
#                                  DIR/secrets.yaml, the three Secrets to `kubectl apply -f`.
#                                  Tokens to hand out: DIR/operator.token, DIR/vehicle.token
#   deploy/kube.sh check           validates the manifests offline: renders them with `kubectl
#                                  kustomize` when kubectl is installed, checks them against the
#                                  images and the proxy configuration (tests/deploy_manifest_test.py),
#                                  and `haproxy -c` of the proxy's configuration as Kubernetes sets
#                                  its environment, when HAProxy is installed
#   deploy/kube.sh play DIR MAP [--port 50091] [--replicas 3]
#                                  runs the manifests with `podman kube play` (deploy/kube_render.py
#                                  --podman says what it changes for podman 4.3, and why): the
#                                  Secrets of DIR (made by `secrets` when missing), MAP in the map
#                                  volume, Services emulated as DNS aliases on a podman network of
#                                  its own; then health, a replay of the demo's sunny traversal
#                                  and a vehicle session through the proxy over TLS with the
#                                  tokens of DIR, and which replicas served. The pods stay up
#                                  until `deploy/kube.sh down`
#   deploy/kube.sh down            removes what `play` made
#
# `kubectl apply --dry-run=client` needs an API server even in client mode (it downloads the
# schemas and the resource list), so it cannot run here; these checks are what can.
#
# `rigloc token new` and rigloc-client come from RIGLOC_BUILD_DIR (default build/) or, when that
# has no build, from the tools image RIGLOC_TOOLS_IMAGE (default rigloc-tools:dev, deploy/podman.sh
# build). On a host where containers may not raise rlimits or cgroups are v1, give podman a
# containers.conf (CONTAINERS_CONF) with default_ulimits and runtime = "runc" (docs/ARCHITECTURE.md).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage() { sed -n '2,33p' "$0" >&2; exit 2; }
network=rigloc-play

tool() {  # program (rigloc or rigloc-client), its arguments (files under $out)
  local bin="${RIGLOC_BUILD_DIR:-$root/build}" path
  path="$bin/tools/rigloc/rigloc"
  [ "$1" = rigloc ] || path="$bin/client/$1"
  if [ -x "$path" ]; then
    "$path" "${@:2}"
  else
    podman run --rm --network host --user "$(id -u):$(id -g)" -v "$out:$out" -v "$root:$root:ro" \
      --entrypoint "$1" "${RIGLOC_TOOLS_IMAGE:-rigloc-tools:dev}" "${@:2}"
  fi
}
rigloc_tool() { tool rigloc "$@"; }

secret_yaml() {  # name, then key=file pairs
  local name=$1 pair
  shift
  printf -- '---\napiVersion: v1\nkind: Secret\nmetadata:\n  name: %s\n  namespace: rigloc\ntype: Opaque\ndata:\n' "$name"
  for pair in "$@"; do
    printf '  %s: %s\n' "${pair%%=*}" "$(base64 -w0 < "${pair#*=}")"
  done
}

case "${1:-}" in
  secrets)
    [ $# -eq 2 ] || usage
    out="$(mkdir -p "$2" && cd "$2" && pwd)"
    command -v openssl >/dev/null || { echo "kube.sh: needs openssl" >&2; exit 1; }
    umask 077
    key="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
    (cd "$out" && set -e
     openssl req -x509 $key -keyout ca.key -out ca.crt -days 365 -subj /CN=rigloc-ca 2>/dev/null
     openssl req $key -keyout tls.key -out tls.csr -subj /CN=rigloc.fleet.example 2>/dev/null
     printf 'subjectAltName=DNS:rigloc.fleet.example\n' > tls.ext
     openssl x509 -req -in tls.csr -CA ca.crt -CAkey ca.key -CAcreateserial -out tls.crt -days 365 \
       -extfile tls.ext 2>/dev/null
     rm -f tls.csr tls.ext ca.srl
     cat tls.crt tls.key > proxy.pem
     openssl rand -hex 24 | tr -d '\n' > redis-password
     printf 'requirepass %s\n' "$(cat redis-password)" > redis.conf)
    rm -f "$out/tokens"
    rigloc_tool token new --file "$out/tokens" --vehicles '*' --role operator > "$out/operator.token"
    rigloc_tool token new --file "$out/tokens" --vehicles "${RIGLOC_VEHICLES:-car-1}" --role vehicle > "$out/vehicle.token"
    {
      secret_yaml rigloc-tls tls.crt="$out/tls.crt" tls.key="$out/tls.key" ca.crt="$out/ca.crt" proxy.pem="$out/proxy.pem"
      secret_yaml rigloc-tokens tokens="$out/tokens"
      secret_yaml rigloc-redis password="$out/redis-password" redis.conf="$out/redis.conf"
    } > "$out/secrets.yaml"
    echo "kube.sh: $out/secrets.yaml (Secrets rigloc-tls, rigloc-tokens, rigloc-redis); keep $out private"
    ;;
  check)
    [ $# -eq 1 ] || usage
    if command -v kubectl >/dev/null; then
      kubectl kustomize "$root/deploy" > /dev/null
      echo "kube.sh: kubectl kustomize deploy/: rendered ($(kubectl kustomize "$root/deploy" | grep -c '^kind:') objects)"
    else
      echo "kube.sh: no kubectl: the kustomize render is skipped"
    fi
    python3 "$root/tests/deploy_manifest_test.py" "$root"
    if command -v haproxy >/dev/null; then
      out="$(mktemp -d)"
      trap 'rm -rf "$out"' EXIT
      openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$out/tls.key" \
        -out "$out/tls.pem" -days 1 -subj /CN=rigloc.fleet.example 2>/dev/null
      cat "$out/tls.key" >> "$out/tls.pem"
      # The environment deploy/kubernetes.yaml gives the proxy (files made here).
      RIGLOC_PROXY_LISTEN=0.0.0.0:50051 RIGLOC_PROXY_CERT="$out/tls.pem" RIGLOC_PROXY_MONITOR=0.0.0.0:8404 \
      RIGLOC_REPLICAS_DNS=rigloc-server-pods.rigloc.svc.cluster.local RIGLOC_REPLICA_CA="$out/tls.pem" \
      RIGLOC_REPLICA_NAME=rigloc.fleet.example haproxy -c -f "$root/deploy/haproxy.cfg" > "$out/check.log" 2>&1 ||
        { cat "$out/check.log" >&2; echo "kube.sh: haproxy -c refused deploy/haproxy.cfg" >&2; exit 1; }
      echo "kube.sh: haproxy -c of deploy/haproxy.cfg with the proxy's Kubernetes environment: valid"
    else
      echo "kube.sh: no haproxy: its configuration check is skipped"
    fi
    ;;
  play)
    [ $# -ge 3 ] || usage
    out="$(mkdir -p "$2" && cd "$2" && pwd)"; map="$(realpath "$3")"; shift 3
    port=50091 replicas=3
    while [ $# -gt 0 ]; do
      case "$1" in
        --port) port="$2"; shift 2 ;;
        --replicas) replicas="$2"; shift 2 ;;
        *) echo "kube.sh play: unknown option '$1'" >&2; exit 2 ;;
      esac
    done
    [ -f "$map" ] || { echo "kube.sh play: map '$map' is not a file" >&2; exit 2; }
    command -v podman >/dev/null || { echo "kube.sh play: needs podman" >&2; exit 1; }
    [ -s "$out/secrets.yaml" ] || "$0" secrets "$out"
    "$0" down > /dev/null 2>&1 || true
    python3 "$root/deploy/kube_render.py" "$root" --podman --port "$port" --replicas "$replicas" > "$out/play.yaml"
    mkdir -p "$out/podman-secrets"
    for secret in $(python3 "$root/deploy/kube_render.py" "$root" --podman-secrets "$out/secrets.yaml" "$out/podman-secrets"); do
      podman secret create "$secret" "$out/podman-secrets/$secret.yaml" > /dev/null
    done
    podman network exists "$network" || podman network create "$network" > /dev/null
    echo "kube.sh play: podman kube play (pods created, not started)"
    podman kube play --start=false --network "$network" "$out/play.yaml" > "$out/play.log" 2>&1 ||
      { grep -v '^\s' "$out/play.log" | tail -5 >&2; exit 1; }
    cp "$map" "$(podman volume inspect rigloc-maps --format '{{.Mountpoint}}')/map.rlm"
    # Services as DNS: each pod's network endpoint (its infra container) gets the names of the
    # Services that select it.
    pods_of() { podman pod ls --format '{{.Name}}' | grep "^$1-pod-[0-9]*$" | sort; }
    while read -r deployment names; do
      for pod in $(pods_of "$deployment"); do
        infra=$(podman pod inspect "$pod" --format '{{.InfraContainerID}}')
        podman network disconnect "$network" "$infra"
        alias_flags=(); for name in $names; do alias_flags+=(--alias "$name"); done
        podman network connect "${alias_flags[@]}" "$network" "$infra"
      done
    done < <(python3 "$root/deploy/kube_render.py" "$root" --aliases)
    for deployment in rigloc-redis rigloc-server rigloc-proxy; do
      for pod in $(pods_of "$deployment"); do podman pod start "$pod" > /dev/null 2>> "$out/play.log"; done
    done
    tls=(--server "127.0.0.1:$port" --tls-ca "$out/ca.crt" --tls-server-name rigloc.fleet.example)
    for _ in $(seq 1 60); do
      tool rigloc-client health "${tls[@]}" --timeout 1 > /dev/null 2>&1 && break
      sleep 1
    done
    echo "kube.sh play: pods: $(podman pod ls --format '{{.Name}}={{.Status}}' | sort | tr '\n' ' ')"
    echo "kube.sh play: health through the proxy (TLS): $(tool rigloc-client health "${tls[@]}" --timeout 5 2>&1)"
    for pod in $(pods_of rigloc-server); do
      echo "kube.sh play: $pod: $(podman exec "$pod-rigloc-server" rigloc-health 2>&1) (its probe)"
    done
    query="$root/out/demo/world/queries/sunny"
    if [ -f "$query/frames.bin" ]; then
      tool rigloc-client replay "${tls[@]}" --token-file "$out/vehicle.token" --query "$query" \
        --out-poses "$out/poses.tum" --out-stats "$out/stats.csv" 2>&1 | tail -1
      tool rigloc-client session "${tls[@]}" --token-file "$out/vehicle.token" --query "$query" \
        --vehicle car-1 --speed 10 --out-dir "$out/session" 2>&1 | tail -2
      echo "kube.sh play: the session's fused poses against the ground truth:"
      tool rigloc eval fusion --groundtruth "$query/groundtruth_vio.txt" --fused "$out/session/fused.tum" \
        --localization "$out/session/localization.tum" 2>&1 | head -3
      # Each replica's own counters, asked at its pod address with the operator token.
      for pod in $(pods_of rigloc-server); do
        ip=$(podman inspect "$(podman pod inspect "$pod" --format '{{.InfraContainerID}}')" \
               --format "{{(index .NetworkSettings.Networks \"$network\").IPAddress}}")
        stats=$(tool rigloc-client stats --server "$ip:50051" --tls-ca "$out/ca.crt" --tls-server-name rigloc.fleet.example \
                  --token-file "$out/operator.token" --timeout 5 2>&1 | tr -d ' ",' | grep -E '^(localize_requests|sessions_opened):' | tr '\n' ' ')
        echo "kube.sh play: $pod ($ip): ${stats:-no stats}"
      done
    else
      echo "kube.sh play: no demo world in out/demo: the replay is skipped (scripts/demo.sh makes it)"
    fi
    echo "kube.sh play: up; \`deploy/kube.sh down\` removes it"
    ;;
  down)
    for pod in $(podman pod ls --format '{{.Name}}' | grep -E '^rigloc-(server|proxy|redis)-pod-[0-9]+$' || true); do
      podman pod rm -f -t 30 "$pod" > /dev/null
    done
    for volume in rigloc-maps rigloc-tls rigloc-tokens rigloc-redis rigloc-proxy tmp data; do
      podman volume rm -f "$volume" > /dev/null 2>&1 || true
    done
    for secret in rigloc-tls rigloc-tokens rigloc-redis; do podman secret rm "$secret" > /dev/null 2>&1 || true; done
    podman network rm -f "$network" > /dev/null 2>&1 || true
    echo "kube.sh down: removed the pods, volumes, secrets and network of kube.sh play"
    ;;
  *) usage ;;
esac
