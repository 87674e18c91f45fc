#!/usr/bin/env bash
# deploy/kube.sh secrets: the Secrets the manifests take, made for real and checked: the
# certificate verifies against the CA for rigloc.fleet.example, the tokens file holds the operator
# and vehicle tokens handed out (rigloc token new's format), secrets.yaml has the three Secrets
# with the keys deploy/kubernetes.yaml mounts, and the files are private. Then deploy/kube.sh
# play's and deploy/kube_render.py's refusals of bad input, and the podman rendering's changes.
set -euo pipefail
root="$1"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
fail() { echo "deploy_secrets_test: $*" >&2; exit 1; }
"$root/deploy/kube.sh" secrets "$out/s" > "$out/log" || { cat "$out/log"; fail "kube.sh secrets failed"; }
s="$out/s"
openssl verify -CAfile "$s/ca.crt" "$s/tls.crt" > /dev/null || fail "tls.crt does not verify against ca.crt"
openssl x509 -in "$s/tls.crt" -noout -ext subjectAltName | grep -q "DNS:rigloc.fleet.example" ||
  fail "tls.crt is not for rigloc.fleet.example"
[ "$(openssl pkey -in "$s/tls.key" -pubout | sha256sum)" = "$(openssl x509 -in "$s/tls.crt" -noout -pubkey | sha256sum)" ] ||
  fail "tls.key is not tls.crt's key"
[ "$(wc -l < "$s/tokens")" -eq 2 ] || fail "the tokens file has $(wc -l < "$s/tokens") lines, expected 2"
grep -q "operator" "$s/tokens" && grep -q "car-1" "$s/tokens" || fail "the tokens file lacks the operator or car-1"
cmp -s "$s/proxy.pem" <(cat "$s/tls.crt" "$s/tls.key") || fail "proxy.pem is not tls.crt and tls.key"
[ -s "$s/operator.token" ] && [ -s "$s/vehicle.token" ] || fail "a token to hand out is empty"
! grep -qF "$(cat "$s/vehicle.token")" "$s/tokens" || fail "the tokens file holds a token in clear (not a hash)"
[ "$(stat -c %a "$s/tls.key")" = 600 ] || fail "tls.key is not private ($(stat -c %a "$s/tls.key"))"
python3 - "$s/secrets.yaml" "$s" <<'PY' || fail "secrets.yaml is wrong"
import base64, sys, yaml
docs = {d["metadata"]["name"]: d for d in yaml.safe_load_all(open(sys.argv[1])) if d}
want = {"rigloc-tls": {"tls.crt", "tls.key", "ca.crt", "proxy.pem"}, "rigloc-tokens": {"tokens"}, "rigloc-redis": {"password", "redis.conf"}}
assert set(docs) == set(want), set(docs)
for name, keys in want.items():
    assert docs[name]["kind"] == "Secret" and docs[name]["metadata"]["namespace"] == "rigloc", name
    assert set(docs[name]["data"]) == keys, (name, docs[name]["data"].keys())
files = {"proxy.pem": "proxy.pem", "tls.crt": "tls.crt", "tls.key": "tls.key", "ca.crt": "ca.crt", "tokens": "tokens", "password": "redis-password", "redis.conf": "redis.conf"}
for name, doc in docs.items():
    for key, value in doc["data"].items():
        assert base64.b64decode(value) == open(sys.argv[2] + "/" + files[key], "rb").read(), (name, key)
PY
# Bad input: no folder given; play with a map that is no file; the renderer's bad arguments.
if "$root/deploy/kube.sh" secrets > /dev/null 2>&1; then fail "kube.sh secrets without a folder succeeded"; fi
expect_error() {  # expected phrase, command...
  local phrase=$1 output
  shift
  if output=$("$@" 2>&1); then fail "'$*' succeeded"; fi
  grep -qF -- "$phrase" <<< "$output" || fail "'$*' did not say '$phrase': $output"
}
expect_error "is not a file" "$root/deploy/kube.sh" play "$out/s" "$out/no-such-map.rlm"
expect_error "unknown option '--bogus'" "$root/deploy/kube.sh" play "$out/s" "$s/tokens" --bogus 1
expect_error "--port 0 is not within 1..65535" python3 "$root/deploy/kube_render.py" "$root" --podman --port 0
expect_error "--replicas 0 must be at least 1" python3 "$root/deploy/kube_render.py" "$root" --replicas 0
printf 'apiVersion: v1\nkind: ConfigMap\nmetadata: {name: x}\n' > "$out/not-secrets.yaml"
expect_error "a ConfigMap is not a Secret" python3 "$root/deploy/kube_render.py" "$root" --podman-secrets "$out/not-secrets.yaml" "$out"
# The podman rendering: no containerPort but the proxy's, no Service, no emptyDir, exec probes.
python3 "$root/deploy/kube_render.py" "$root" --podman --port 50091 --replicas 2 > "$out/play.yaml"
python3 - "$out/play.yaml" <<'PY' || fail "the podman rendering is wrong"
import sys, yaml
docs = [d for d in yaml.safe_load_all(open(sys.argv[1])) if d]
kinds = {d["kind"] for d in docs}
assert not kinds & {"Service", "Namespace", "PodDisruptionBudget"}, kinds
deps = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Deployment"}
assert deps["rigloc-server"]["spec"]["replicas"] == 2 and deps["rigloc-proxy"]["spec"]["replicas"] == 1
for name, dep in deps.items():
    pod = dep["spec"]["template"]["spec"]
    assert not any("emptyDir" in v for v in pod.get("volumes", [])), name
    for c in pod["containers"]:
        ports = c.get("ports", [])
        assert ports == ([] if name != "rigloc-proxy" else [{"name": "grpc", "containerPort": 50051, "hostPort": 50091}]), (name, ports)
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            assert "grpc" not in c.get(probe, {}), (name, probe)
PY
echo "deploy_secrets_test: the Secrets are made and consistent; bad input is refused by name; the podman rendering holds"
