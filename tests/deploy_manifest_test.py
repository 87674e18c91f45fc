#!/usr/bin/env python3
"""Checks deploy/kubernetes.yaml offline, against the images and the proxy configuration.

kubectl's client-side dry run needs an API server, so nothing else validates the manifests
here. These rules check what a cluster would only show at run time: every object a pod refers to
is defined (claims, ConfigMaps, the Secrets that deploy/kube.sh makes, Services), selectors
select, probes point at ports the image serves, the image's numeric user is the one the pod
asserts, files the server is given lie under mounted volumes, a read-only root still has its
writable folders, the grace period covers preStop and the drain, and the proxy's configuration
reaches the replicas on the ports they listen on.

Usage: deploy_manifest_test.py REPO_ROOT. It checks the manifest (exit 1 naming each problem),
then checks that each of a set of broken copies is refused with the expected problem.
"""
import copy
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "deploy"))
from kube_render import render  # noqa: E402 (deploy/kube_render.py: kustomize's rendering)

# What deploy/kube.sh secrets makes: name -> keys.
SECRETS = {"rigloc-tls": {"tls.crt", "tls.key", "ca.crt", "proxy.pem"}, "rigloc-tokens": {"tokens"},
           "rigloc-redis": {"password", "redis.conf"}}


def image_facts(root):
    """The server stage's numeric user and entrypoint flags, from the Dockerfile."""
    text = root.joinpath("Dockerfile").read_text().replace("\\\n", " ")
    stage = text[text.index("AS server"):]
    user = re.search(r"^USER (\d+):(\d+)", stage, re.M)
    entry = json.loads(re.search(r"^ENTRYPOINT (\[.*\])", stage, re.M).group(1))
    flags = {entry[i]: entry[i + 1] for i in range(1, len(entry) - 1) if entry[i].startswith("--")}
    return {"uid": int(user.group(1)), "gid": int(user.group(2)), "flags": flags}


def port_of(address):
    return int(address.rsplit(":", 1)[1])


def check(docs, image, haproxy_cfg):
    problems = []
    by_kind = {}
    for doc in docs:
        by_kind.setdefault(doc["kind"], {})[doc["metadata"]["name"]] = doc
    deployments = by_kind.get("Deployment", {})
    services = by_kind.get("Service", {})

    def template_labels(name):
        return deployments[name]["spec"]["template"]["metadata"].get("labels", {})

    def selects(selector, labels):
        return all(labels.get(k) == v for k, v in selector.items())

    for name, dep in deployments.items():
        spec, pod = dep["spec"], dep["spec"]["template"]["spec"]
        if not selects(spec["selector"]["matchLabels"], template_labels(name)):
            problems.append(f"Deployment {name}: its selector does not select its own pods")
        context = pod.get("securityContext", {})
        if context.get("runAsNonRoot") is not True or not isinstance(context.get("runAsUser"), int) \
                or context.get("runAsUser") == 0:
            problems.append(f"Deployment {name}: the pod must set runAsNonRoot and a numeric non-root runAsUser")
        if spec.get("replicas", 1) > 1 and "podAntiAffinity" not in pod.get("affinity", {}):
            problems.append(f"Deployment {name}: {spec['replicas']} replicas without podAntiAffinity")
        volumes = {v["name"]: v for v in pod.get("volumes", [])}
        for volume in volumes.values():
            if "persistentVolumeClaim" in volume:
                claim = volume["persistentVolumeClaim"]["claimName"]
                if claim not in by_kind.get("PersistentVolumeClaim", {}):
                    problems.append(f"Deployment {name}: volume {volume['name']} uses claim {claim}, which is not defined")
            if "configMap" in volume and volume["configMap"]["name"] not in by_kind.get("ConfigMap", {}):
                problems.append(f"Deployment {name}: ConfigMap {volume['configMap']['name']} is not defined")
            if "secret" in volume:
                secret = volume["secret"]["secretName"]
                if secret not in SECRETS:
                    problems.append(f"Deployment {name}: Secret {secret} is not one deploy/kube.sh secrets makes")
                for item in volume["secret"].get("items", []):
                    if item["key"] not in SECRETS.get(secret, set()):
                        problems.append(f"Deployment {name}: Secret {secret} has no key {item['key']}")
        for container in pod["containers"]:
            where = f"Deployment {name}, container {container['name']}"
            for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
                if probe not in container:
                    problems.append(f"{where}: no {probe}")
            sc = container.get("securityContext", {})
            if sc.get("allowPrivilegeEscalation") is not False or sc.get("readOnlyRootFilesystem") is not True \
                    or "ALL" not in sc.get("capabilities", {}).get("drop", []):
                problems.append(f"{where}: securityContext must forbid privilege escalation, drop ALL "
                                "capabilities and make the root file system read-only")
            if "memory" not in container.get("resources", {}).get("limits", {}):
                problems.append(f"{where}: no memory limit")
            mounts = container.get("volumeMounts", [])
            for mount in mounts:
                if mount["name"] not in volumes:
                    problems.append(f"{where}: mount {mount['name']} has no volume")
            ports = {p["name"]: p["containerPort"] for p in container.get("ports", [])}
            for env in container.get("env", []):
                ref = env.get("valueFrom", {}).get("secretKeyRef")
                if ref and ref["key"] not in SECRETS.get(ref["name"], set()):
                    problems.append(f"{where}: env {env['name']} refers to {ref['name']}/{ref['key']}, which kube.sh does not make")
            for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
                for kind in ("grpc", "httpGet", "tcpSocket"):
                    port = container.get(probe, {}).get(kind, {}).get("port")
                    if isinstance(port, str) and port not in ports:
                        problems.append(f"{where}: {probe} uses port {port}, which the container does not name")
            if container["name"] == "rigloc-server":
                problems += check_server(where, pod, container, image, ports, mounts, services, volumes)
            if container["name"] == "haproxy":
                problems += check_proxy(where, container, deployments, services, mounts, haproxy_cfg, image)

    for name, pdb in by_kind.get("PodDisruptionBudget", {}).items():
        if not any(selects(pdb["spec"]["selector"]["matchLabels"], template_labels(d)) for d in deployments):
            problems.append(f"PodDisruptionBudget {name}: selects no Deployment's pods")
    for name, service in services.items():
        selected = [d for d in deployments if selects(service["spec"]["selector"], template_labels(d))]
        if not selected:
            problems.append(f"Service {name}: selects no Deployment's pods")
            continue
        named = {p["name"] for c in deployments[selected[0]]["spec"]["template"]["spec"]["containers"]
                 for p in c.get("ports", [])}
        for port in service["spec"]["ports"]:
            if isinstance(port["targetPort"], str) and port["targetPort"] not in named:
                problems.append(f"Service {name}: targetPort {port['targetPort']} is not a port of {selected[0]}")
    for name, claim in by_kind.get("PersistentVolumeClaim", {}).items():
        if claim["spec"]["accessModes"] != ["ReadOnlyMany"]:
            problems.append(f"PersistentVolumeClaim {name}: the map volume must be ReadOnlyMany")
    return problems


def flag(args, name):
    return args[args.index(name) + 1] if name in args else None


def under_mount(path, mounts):
    return any(path.startswith(m["mountPath"].rstrip("/") + "/") for m in mounts)


def check_server(where, pod, container, image, ports, mounts, services, volumes):
    problems = []
    args = container.get("args", [])
    if pod["securityContext"].get("runAsUser") != image["uid"]:
        problems.append(f"{where}: runAsUser {pod['securityContext'].get('runAsUser')} is not the image's user {image['uid']}")
    health = port_of(flag(args, "--health-listen") or image["flags"]["--health-listen"])
    listen = port_of(flag(args, "--listen") or image["flags"]["--listen"])
    if ports.get("health") != health:
        problems.append(f"{where}: port 'health' is {ports.get('health')}, the server's --health-listen port is {health}")
    if ports.get("grpc") != listen:
        problems.append(f"{where}: port 'grpc' is {ports.get('grpc')}, the server listens on {listen}")
    for probe in ("startupProbe", "readinessProbe"):
        port = container[probe].get("grpc", {}).get("port") if probe in container else None
        if port not in (health, "health"):
            problems.append(f"{where}: {probe} must ask gRPC health on the plaintext health port {health}")
    liveness = container.get("livenessProbe", {}).get("exec", {}).get("command", [])
    if "--any-status" not in liveness:
        problems.append(f"{where}: the livenessProbe must accept any answer (rigloc-health --any-status): "
                        "a saturated or draining server is alive")
    for name in ("--map", "--tls-cert", "--tls-key", "--tokens", "--session-store-password-file"):
        value = flag(args, name)
        if value and not under_mount(value, mounts):
            problems.append(f"{where}: {name} {value} is not under a mounted volume")
    health_file = flag(args, "--health-file") or image["flags"].get("--health-file")
    if health_file and not under_mount(health_file, mounts):
        problems.append(f"{where}: --health-file {health_file} is not on a writable volume (the root is read-only)")
    maps = [m for m in mounts if volumes.get(m["name"], {}).get("persistentVolumeClaim")]
    if not maps or not all(m.get("readOnly") for m in maps):
        problems.append(f"{where}: the map volume must be mounted read-only")
    store = flag(args, "--session-store")
    if store:
        host, port = re.match(r"redis://([^:/]+):(\d+)", store).groups()
        if host not in services or int(port) not in [p["port"] for p in services[host]["spec"]["ports"]]:
            problems.append(f"{where}: --session-store {store} is no Service's name and port")
    if "$(POD_NAME)" in args and not any(e["name"] == "POD_NAME" for e in container.get("env", [])):
        problems.append(f"{where}: args use $(POD_NAME), which env does not define")
    sleep = container.get("lifecycle", {}).get("preStop", {}).get("exec", {}).get("command", [])
    if not sleep:
        problems.append(f"{where}: no preStop (the endpoint must drop before the drain)")
    pre_stop = float(sleep[-1]) if sleep and sleep[0] == "sleep" else 0
    drain = float(flag(args, "--drain-timeout") or 10)
    grace = pod.get("terminationGracePeriodSeconds", 30)
    if grace < pre_stop + drain + 2:
        problems.append(f"{where}: terminationGracePeriodSeconds {grace} < preStop {pre_stop} s + drain {drain} s + 2 s")
    return problems


def check_proxy(where, container, deployments, services, mounts, haproxy_cfg, image):
    problems = []
    env = {e["name"]: e.get("value") for e in container.get("env", [])}
    config = flag(container.get("args", []), "-f") or "/etc/haproxy/haproxy.cfg"
    if not under_mount(config, mounts):
        problems.append(f"{where}: -f {config} is not under a mounted volume (the ConfigMap)")
    dns = env.get("RIGLOC_REPLICAS_DNS", "")
    service = dns.split(".")[0]
    if service not in services or services[service]["spec"].get("clusterIP") != "None":
        problems.append(f"{where}: RIGLOC_REPLICAS_DNS {dns!r} is not a headless Service")
    for name in ("RIGLOC_PROXY_CERT", "RIGLOC_REPLICA_CA"):
        if not env.get(name) or not under_mount(env[name], mounts):
            problems.append(f"{where}: {name} is not a file under a mounted volume")
    template = re.search(r"^\s*server-template .*$", haproxy_cfg, re.M)
    if not template:
        problems.append("deploy/haproxy.cfg: no server-template for RIGLOC_REPLICAS_DNS")
    else:
        line = template.group(0)
        data = int(re.search(r':(\d+)"', line).group(1))
        check = int(re.search(r"check port (\d+)", line).group(1))
        listen, health = port_of(image["flags"]["--listen"]), port_of(image["flags"]["--health-listen"])
        if (data, check) != (listen, health):
            problems.append(f"deploy/haproxy.cfg: the server-template reaches ports {data} (data) and {check} "
                            f"(check), the replicas listen on {listen} and {health}")
    return problems


def mutations():
    """(what is broken, how, a phrase the refusal must contain)."""
    def server(docs):
        return next(d for d in docs if d["kind"] == "Deployment" and d["metadata"]["name"] == "rigloc-server")

    def container(docs):
        return server(docs)["spec"]["template"]["spec"]["containers"][0]

    def arg(docs, name, value):
        args = container(docs)["args"]
        args[args.index(name) + 1] = value

    yield "no readiness probe", lambda d: container(d).pop("readinessProbe"), "no readinessProbe"
    yield "root user", lambda d: server(d)["spec"]["template"]["spec"]["securityContext"].update(runAsUser=0), \
        "numeric non-root runAsUser"
    yield "another user than the image's", \
        lambda d: server(d)["spec"]["template"]["spec"]["securityContext"].update(runAsUser=1000), "image's user"
    yield "undefined claim", lambda d: [d.remove(x) for x in list(d) if x["kind"] == "PersistentVolumeClaim"], \
        "not defined"
    yield "probe on the TLS port", lambda d: container(d)["readinessProbe"].update(grpc={"port": 50051}), \
        "plaintext health port"
    yield "liveness fails when saturated", \
        lambda d: container(d)["livenessProbe"]["exec"].update(command=["rigloc-health"]), "--any-status"
    yield "map outside the mounts", lambda d: arg(d, "--map", "/data/map.rlm"), "not under a mounted volume"
    yield "short grace period", lambda d: server(d)["spec"]["template"]["spec"].update(
        terminationGracePeriodSeconds=10), "terminationGracePeriodSeconds"
    yield "store on no Service", lambda d: arg(d, "--session-store", "redis://redis:6379"), "no Service's name"
    yield "unknown Secret", lambda d: server(d)["spec"]["template"]["spec"]["volumes"][1]["secret"].update(
        secretName="tls"), "not one deploy/kube.sh"
    yield "writable root", lambda d: container(d)["securityContext"].update(readOnlyRootFilesystem=False), \
        "read-only"
    yield "PDB selecting nothing", lambda d: next(x for x in d if x["kind"] == "PodDisruptionBudget")[
        "spec"]["selector"]["matchLabels"].update({"app.kubernetes.io/name": "x"}), "selects no Deployment"
    yield "no anti-affinity", lambda d: server(d)["spec"]["template"]["spec"].pop("affinity"), "podAntiAffinity"


def main():
    root = Path(sys.argv[1] if len(sys.argv) > 1 else ".").resolve()
    docs, image = render(root), image_facts(root)
    haproxy_cfg = (root / "deploy/haproxy.cfg").read_text()
    problems = check(docs, image, haproxy_cfg)
    for problem in problems:
        print("problem:", problem)
    if problems:
        return 1
    print(f"deploy/kubernetes.yaml: {len(docs)} objects, every rule holds")
    failed = 0
    for what, mutate, phrase in mutations():
        broken = copy.deepcopy(docs)
        mutate(broken)
        found = check(broken, image, haproxy_cfg)
        if not any(phrase in p for p in found):
            print(f"self-check failed: a manifest with {what} was not refused with '{phrase}' (got {found})")
            failed += 1
    broken_cfg = haproxy_cfg.replace("check port 50052", "check port 50051")
    if not any("server-template reaches" in p for p in check(docs, image, broken_cfg)):
        print("self-check failed: a proxy checking the data port was not refused")
        failed += 1
    if failed:
        return 1
    print(f"every one of {len(list(mutations())) + 1} broken copies was refused by name")
    return 0


if __name__ == "__main__":
    sys.exit(main())
