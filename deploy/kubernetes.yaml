# rigloc-server on Kubernetes, as a fleet reaches it over the internet:
#  - TLS from the Secret rigloc-tls (tls.crt, tls.key, ca.crt; e.g. made by cert-manager for
#    rigloc.fleet.example), per-vehicle credentials from the Secret rigloc-tokens (key `tokens`,
#    lines written by `rigloc token new`; docs/API.md, "Credentials");
#  - Prometheus metrics on port 9464 (plaintext, cluster-internal; scraped through the
#    prometheus.io annotations or a ServiceMonitor);
#  - the map from a read-only volume, reloaded without downtime: put the new file beside the old
#    one and call ReloadMap with an operator token
#      rigloc-client reload --server rigloc.fleet.example:50051 --tls-ca ca.crt \
#          --token-file operator.token --map-file city-2027-01.rlm
#    or replace map.rlm and send SIGHUP (which also rereads the tokens after a Secret update):
#      kubectl exec deploy/rigloc-server -- kill -HUP 1
# Probes: Kubernetes' grpc probes speak plaintext only, so they run the image's client over TLS.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rigloc-server
spec:
  replicas: 2
  selector:
    matchLabels: {app: rigloc-server}
  template:
    metadata:
      labels: {app: rigloc-server}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM drains (sessions told to reconnect); leave it the drain timeout and some.
      terminationGracePeriodSeconds: 30
      containers:
        - name: rigloc-server
          image: rigloc:latest
          args: ["--map", "/maps/map.rlm", "--threads", "4",
                 "--tls-cert", "/etc/rigloc/tls/tls.crt", "--tls-key", "/etc/rigloc/tls/tls.key",
                 "--tokens", "/etc/rigloc/tokens/tokens",
                 "--metrics-listen", "0.0.0.0:9464",
                 "--drain-timeout", "20", "--log-format", "json"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            exec:
              command: ["rigloc-client", "health", "--server", "127.0.0.1:50051", "--timeout", "2",
                        "--tls-ca", "/etc/rigloc/tls/ca.crt", "--tls-server-name", "rigloc.fleet.example"]
            initialDelaySeconds: 5
            periodSeconds: 5
          livenessProbe:
            exec:
              command: ["rigloc-client", "health", "--server", "127.0.0.1:50051", "--timeout", "5",
                        "--tls-ca", "/etc/rigloc/tls/ca.crt", "--tls-server-name", "rigloc.fleet.example"]
            initialDelaySeconds: 60
            periodSeconds: 10
            # NOT_SERVING also while saturated or draining: only a long run of failures restarts.
            failureThreshold: 6
          resources:
            # The map is held twice during a reload: size the memory for two maps plus ~200 MB.
            requests: {cpu: "2", memory: 1Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: maps, mountPath: /maps, readOnly: true}
            - {name: tls, mountPath: /etc/rigloc/tls, readOnly: true}
            - {name: tokens, mountPath: /etc/rigloc/tokens, readOnly: true}
      volumes:
        - name: maps
          persistentVolumeClaim: {claimName: rigloc-maps}
        - name: tls
          secret: {secretName: rigloc-tls}
        - name: tokens
          secret: {secretName: rigloc-tokens, defaultMode: 0400}
---
apiVersion: v1
kind: Service
metadata:
  name: rigloc-server
spec:
  selector: {app: rigloc-server}
  # Vehicle sessions live in one replica's memory: a vehicle that reconnects (to resume its
  # session within --session-idle-timeout) must reach the same pod.
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP: {timeoutSeconds: 600}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
---
# Metrics stay inside the cluster.
apiVersion: v1
kind: Service
metadata:
  name: rigloc-server-metrics
spec:
  selector: {app: rigloc-server}
  clusterIP: None
  ports:
    - {name: metrics, port: 9464, targetPort: metrics}
