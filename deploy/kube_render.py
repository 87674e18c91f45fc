#!/usr/bin/env python3
"""Renders deploy/kubernetes.yaml as kustomize does (plus the proxy's ConfigMap from
deploy/haproxy.cfg, deploy/kustomization.yaml), without kubectl; with --podman, changed for
`podman kube play` (podman 4.3), each change because podman differs from Kubernetes:

  - containerPorts are dropped: podman publishes every containerPort on the host, so three
    replicas on 50051 collide (pods reach each other over the podman network without them);
    the proxy's gRPC port alone is published, on --port, and the proxy runs one replica;
  - Services are dropped (podman ignores them); deploy/kube.sh play gives each pod a Service
    selects its names as network aliases (NAME and NAME.NAMESPACE.svc.cluster.local), which
    podman's DNS (aardvark) answers as a cluster's DNS would;
  - grpc probes become exec probes running rigloc-health (podman 4.3 ignores grpc probes);
  - emptyDir volumes are dropped, and the root of a container that mounted one is writable
    instead: podman 4.3 makes an emptyDir a named volume that every pod of a Deployment shares,
    so the replicas would share /tmp, where each keeps its --health-file;
  - Secrets are not played: podman 4.3 writes a `data` value into a secret volume as it stands
    (still base64-encoded) and ignores stringData, while its kube play refuses values that are
    not base64. --podman-secrets FILE DIR writes each Secret of FILE (deploy/kube.sh secrets'
    secrets.yaml) with its values decoded as DIR/NAME.yaml, for `podman secret create NAME`.
The map claim becomes a podman volume, which deploy/kube.sh play fills before starting the pods.

Usage: kube_render.py ROOT [--podman] [--port 50051] [--replicas 3]  (YAML on stdout)
       kube_render.py ROOT --aliases | --podman-secrets FILE DIR
"""
import argparse
import base64
import sys
from pathlib import Path

import yaml



def render(root):
    """The objects kustomize makes from deploy/ (namespace set, ConfigMaps generated)."""
    docs = [d for d in yaml.safe_load_all((root / "deploy/kubernetes.yaml").read_text()) if d]
    kustomization = yaml.safe_load((root / "deploy/kustomization.yaml").read_text())
    namespace = kustomization.get("namespace")
    for generator in kustomization.get("configMapGenerator", []):
        data = {}
        for entry in generator["files"]:
            key, _, path = entry.partition("=")
            data[key if path else Path(key).name] = (root / "deploy" / (path or key)).read_text()
        docs.append({"apiVersion": "v1", "kind": "ConfigMap",
                     "metadata": {"name": generator["name"], "namespace": namespace}, "data": data})
    if namespace:
        for doc in docs:
            if doc["kind"] != "Namespace":
                doc["metadata"]["namespace"] = namespace
    return docs


def for_podman(docs, port, replicas):
    out = []
    for doc in docs:
        if doc["kind"] in ("Namespace", "Service", "PodDisruptionBudget"):
            continue  # podman has no use for them (it would ignore them)
        if doc["kind"] == "Deployment":
            name = doc["metadata"]["name"]
            spec = doc["spec"]
            if name == "rigloc-server":
                spec["replicas"] = replicas
            if name == "rigloc-proxy":
                spec["replicas"] = 1
            for container in spec["template"]["spec"]["containers"]:
                published = [p for p in container.get("ports", []) if name == "rigloc-proxy" and p["name"] == "grpc"]
                for p in published:
                    p["hostPort"] = port
                container["ports"] = published
                if not published:
                    container.pop("ports")
                pod = spec["template"]["spec"]
                empty = {v["name"] for v in pod.get("volumes", []) if "emptyDir" in v}
                mounts = container.get("volumeMounts", [])
                if any(m["name"] in empty for m in mounts):
                    container["volumeMounts"] = [m for m in mounts if m["name"] not in empty]
                    container.setdefault("securityContext", {})["readOnlyRootFilesystem"] = False
                for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
                    if "grpc" in container.get(probe, {}):
                        container[probe].pop("grpc")
                        container[probe]["exec"] = {"command": ["rigloc-health"]}
            pod = spec["template"]["spec"]
            pod["volumes"] = [v for v in pod.get("volumes", []) if "emptyDir" not in v]
        out.append(doc)
    return out


def write_podman_secrets(path, folder):
    """Each Secret of `path` with its values decoded, as folder/NAME.yaml; returns the names."""
    names = []
    for doc in (d for d in yaml.safe_load_all(Path(path).read_text()) if d):
        if doc.get("kind") != "Secret":
            raise SystemExit(f"kube_render: {path}: a {doc.get('kind')} is not a Secret")
        doc["data"] = {k: base64.b64decode(v).decode() for k, v in doc.get("data", {}).items()}
        name = doc["metadata"]["name"]
        target = Path(folder) / f"{name}.yaml"
        target.write_text(yaml.safe_dump(doc, sort_keys=False))
        target.chmod(0o600)
        names.append(name)
    return names


def aliases(docs):
    """Per Deployment, the DNS names of the Services that select its pods."""
    out = {}
    deployments = [d for d in docs if d["kind"] == "Deployment"]
    for service in (d for d in docs if d["kind"] == "Service"):
        namespace = service["metadata"].get("namespace", "default")
        for dep in deployments:
            labels = dep["spec"]["template"]["metadata"].get("labels", {})
            if all(labels.get(k) == v for k, v in service["spec"]["selector"].items()):
                name = service["metadata"]["name"]
                out.setdefault(dep["metadata"]["name"], []).extend([name, f"{name}.{namespace}.svc.cluster.local"])
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root")
    parser.add_argument("--podman", action="store_true")
    parser.add_argument("--port", type=int, default=50051)
    parser.add_argument("--replicas", type=int, default=3)
    parser.add_argument("--podman-secrets", nargs=2, metavar=("FILE", "DIR"),
                        help="write FILE's Secrets decoded as DIR/NAME.yaml and print their names")
    parser.add_argument("--aliases", action="store_true",
                        help="print 'DEPLOYMENT ALIAS...' lines (the Services' DNS names) instead")
    args = parser.parse_args()
    if not 1 <= args.port <= 65535:
        parser.error(f"--port {args.port} is not within 1..65535")
    if args.replicas < 1:
        parser.error(f"--replicas {args.replicas} must be at least 1")
    docs = render(Path(args.root).resolve())
    if args.aliases:
        for deployment, names in aliases(docs).items():
            print(deployment, *names)
        return 0
    if args.podman_secrets:
        print(*write_podman_secrets(*args.podman_secrets))
        return 0
    if args.podman:
        docs = for_podman(docs, args.port, args.replicas)
    yaml.safe_dump_all(docs, sys.stdout, sort_keys=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
