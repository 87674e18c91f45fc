#!/usr/bin/env bash
# The Kubernetes manifests (deploy/kubernetes.yaml, deploy/kustomization.yaml) off a cluster:
#
#   deploy/kube.sh secrets DIR     makes what the manifests take from Secrets, never committed:
#                                  a CA and a certificate for rigloc.fleet.example (openssl), the
#                                  tokens file with an operator token and one vehicle token per
#                                  --vehicles entry (`rigloc token new`), a Redis password; and
#                                  DIR/secrets.yaml, the three Secrets to `kubectl apply -f`.
#                                  Tokens to hand out: DIR/operator.token, DIR/vehicle.token
#   deploy/kube.sh check           validates the manifests offline: renders them with `kubectl
#                                  kustomize` when kubectl is installed, checks them against the
#                                  images and the proxy configuration (tests/deploy_manifest_test.py),
#                                  and `haproxy -c` of the proxy's configuration as Kubernetes sets
#                                  its environment, when HAProxy is installed
#
# `kubectl apply --dry-run=client` needs an API server even in client mode (it downloads the
# schemas and the resource list), so it cannot run here; these checks are what can.
#
# `rigloc token new` comes from RIGLOC_BUILD_DIR (default build/) or, when that has no build, from
# the tools image RIGLOC_TOOLS_IMAGE (default rigloc-tools:dev, deploy/podman.sh build).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage() { sed -n '2,21p' "$0" >&2; exit 2; }

rigloc_tool() {  # rigloc arguments (files under $out)
  local bin="${RIGLOC_BUILD_DIR:-$root/build}"
  if [ -x "$bin/tools/rigloc/rigloc" ]; then
    "$bin/tools/rigloc/rigloc" "$@"
  else
    podman run --rm --network none --user "$(id -u):$(id -g)" -v "$out:$out" --entrypoint rigloc \
      "${RIGLOC_TOOLS_IMAGE:-rigloc-tools:dev}" "$@"
  fi
}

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
     openssl rand -hex 24 | tr -d '\n' > redis-password)
    rm -f "$out/tokens"
    rigloc_tool token new --file "$out/tokens" --vehicles '*' --role operator > "$out/operator.token"
    rigloc_tool token new --file "$out/tokens" --vehicles "${RIGLOC_VEHICLES:-car-1}" --role vehicle > "$out/vehicle.token"
    {
      secret_yaml rigloc-tls tls.crt="$out/tls.crt" tls.key="$out/tls.key" ca.crt="$out/ca.crt"
      secret_yaml rigloc-tokens tokens="$out/tokens"
      secret_yaml rigloc-redis password="$out/redis-password"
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
      openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$out/tls.pem.key" \
        -out "$out/tls.pem" -days 1 -subj /CN=rigloc.fleet.example 2>/dev/null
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
  *) usage ;;
esac
