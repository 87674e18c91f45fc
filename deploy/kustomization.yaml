# `kubectl apply -k deploy/` (or `kubectl kustomize deploy/` to render): deploy/kubernetes.yaml
# plus the proxy's ConfigMap made from deploy/haproxy.cfg, so that the proxy on Kubernetes runs
# the same configuration file as deploy/test.sh and the tests (its `.if defined(...)` blocks
# switch to DNS discovery and TLS by environment).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: rigloc
resources:
  - kubernetes.yaml
configMapGenerator:
  - name: rigloc-proxy
    files: [haproxy.cfg]
generatorOptions:
  # A fixed name (pods refer to it); a changed config is rolled out with
  # `kubectl rollout restart deploy/rigloc-proxy`.
  disableNameSuffixHash: true
