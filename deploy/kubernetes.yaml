# rigloc on Kubernetes, the whole system (docs/ARCHITECTURE.md, "Deployment"):
#
#   fleet --TLS--> Service rigloc (LoadBalancer :50051) --> Deployment rigloc-proxy (HAProxy,
#   2 pods; config deploy/haproxy.cfg as the ConfigMap rigloc-proxy) --TLS, consistent hash on
#   x-vehicle-id--> Deployment rigloc-server (3 pods, found through the headless Service
#   rigloc-server-pods) --> Deployment rigloc-redis (the session store, Service rigloc-redis)
#
# Rendered with kustomize (deploy/kustomization.yaml adds the proxy's ConfigMap from
# deploy/haproxy.cfg): `kubectl apply -k deploy/`, or `kubectl kustomize deploy/` to see it.
# The images are deploy/podman.sh's (localhost/rigloc:dev, localhost/rigloc-proxy:dev,
# localhost/rigloc-redis:dev): push them to the cluster's registry and change `image:` (or use
# kustomize's `images:`).
#
# Made beforehand, never committed: the Secrets rigloc-tls (tls.crt, tls.key, ca.crt, and
# proxy.pem = tls.crt + tls.key for HAProxy: the name rigloc.fleet.example for the fleet and for
# the proxy's connections to the replicas),
# rigloc-tokens (tokens: lines of `rigloc token new`) and rigloc-redis (password for rigloc,
# redis.conf with `requirepass` for Redis). Secret volumes say `optional: false` explicitly:
# podman 4.3's kube play crashes on a secret volume without it. `deploy/kube.sh
# secrets DIR` makes all three (openssl, rigloc token new) as a YAML file to apply, plus the
# vehicle and operator tokens to hand out. The map: the PersistentVolumeClaim rigloc-maps
# (ReadOnlyMany) holds map.rlm; put a new file beside it and call ReloadMap with an operator
# token, or replace map.rlm and `kubectl exec deploy/rigloc-server -- kill -HUP 1`.
#
# `deploy/kube.sh check` validates this file offline (kustomize, the consistency rules of
# tests/deploy_manifest_test.py); `deploy/kube.sh play` runs it with `podman kube play`.
apiVersion: v1
kind: Namespace
metadata:
  name: rigloc
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: rigloc-maps
  namespace: rigloc
spec:
  # Many pods on many nodes read the same map files; nobody writes them through this claim.
  accessModes: [ReadOnlyMany]
  resources:
    requests: {storage: 10Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rigloc-server
  namespace: rigloc
  labels: {app.kubernetes.io/name: rigloc-server, app.kubernetes.io/part-of: rigloc}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: rigloc-server}
  strategy:
    # One pod at a time: its vehicles resume from the session store on the others.
    rollingUpdate: {maxUnavailable: 1, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: rigloc-server, app.kubernetes.io/part-of: rigloc}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # preStop (5 s) + drain (--drain-timeout 20 s) + margin.
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      affinity:
        # Replicas on different nodes, so that one node's failure moves only a share of the fleet.
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels: {app.kubernetes.io/name: rigloc-server}
      containers:
        - name: rigloc-server
          image: localhost/rigloc:dev
          # The image's entrypoint listens on 0.0.0.0:50051 (TLS here) and serves health alone,
          # plaintext, on 0.0.0.0:50052 (--health-listen) for the probes and the proxy's checks.
          args: ["--map", "/maps/map.rlm", "--threads", "4",
                 "--tls-cert", "/etc/rigloc/tls/tls.crt", "--tls-key", "/etc/rigloc/tls/tls.key",
                 "--tokens", "/etc/rigloc/tokens/tokens",
                 "--session-store", "redis://rigloc-redis:6379",
                 "--session-store-password-file", "/etc/rigloc/redis/password",
                 "--metrics-listen", "0.0.0.0:9464",
                 "--drain-timeout", "20", "--log-format", "json"]
          # The replica's name in the store's leases: the default, host name and pid, is the
          # pod's name (podman kube play does not expand $(VAR) in args; Kubernetes does).
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: health, containerPort: 50052}
            - {name: metrics, containerPort: 9464}
          # gRPC health on the plaintext health port (Kubernetes' grpc probes speak no TLS).
          # Startup: the map loads first (a city map takes longer than liveness allows): up to
          # 5 min. Readiness: SERVING (not while draining, stalled or saturated). Liveness: any
          # answer (rigloc-health --any-status): a saturated or draining server is alive.
          startupProbe:
            grpc: {port: 50052}
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            grpc: {port: 50052}
            periodSeconds: 2
            failureThreshold: 1
            successThreshold: 1
          livenessProbe:
            exec:
              command: ["rigloc-health", "--any-status", "--timeout", "5"]
            periodSeconds: 10
            timeoutSeconds: 6
            failureThreshold: 3
          lifecycle:
            # Endpoints and the proxy's DNS take a few seconds to drop a terminating pod: keep
            # serving meanwhile, then SIGTERM drains (sessions told to reconnect, state in Redis).
            preStop:
              exec:
                command: ["sleep", "5"]
          resources:
            # The map is held twice during a reload: size the memory for two maps plus ~200 MB.
            requests: {cpu: "2", memory: 1Gi}
            limits: {memory: 4Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: maps, mountPath: /maps, readOnly: true}
            - {name: tls, mountPath: /etc/rigloc/tls, readOnly: true}
            - {name: tokens, mountPath: /etc/rigloc/tokens, readOnly: true}
            - {name: redis, mountPath: /etc/rigloc/redis, readOnly: true}
            - {name: tmp, mountPath: /tmp}  # --health-file
      volumes:
        - name: maps
          persistentVolumeClaim: {claimName: rigloc-maps, readOnly: true}
        - name: tls
          secret: {secretName: rigloc-tls, defaultMode: 0440, optional: false}
        - name: tokens
          secret: {secretName: rigloc-tokens, defaultMode: 0440, optional: false}
        - name: redis
          secret: {secretName: rigloc-redis, defaultMode: 0440, optional: false,
                   items: [{key: password, path: password}]}
        - name: tmp
          emptyDir: {medium: Memory, sizeLimit: 1Mi}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: rigloc-server
  namespace: rigloc
spec:
  # A node drain takes one replica at a time.
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: rigloc-server}
---
# The replicas' addresses for the proxy (DNS, ready pods only).
apiVersion: v1
kind: Service
metadata:
  name: rigloc-server-pods
  namespace: rigloc
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: rigloc-server}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: health, port: 50052, targetPort: health}
    - {name: metrics, port: 9464, targetPort: metrics}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rigloc-proxy
  namespace: rigloc
  labels: {app.kubernetes.io/name: rigloc-proxy, app.kubernetes.io/part-of: rigloc}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: rigloc-proxy}
  template:
    metadata:
      labels: {app.kubernetes.io/name: rigloc-proxy, app.kubernetes.io/part-of: rigloc}
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels: {app.kubernetes.io/name: rigloc-proxy}
      containers:
        - name: haproxy
          image: localhost/rigloc-proxy:dev
          args: ["-db", "-f", "/etc/haproxy/haproxy.cfg"]
          env:
            - {name: RIGLOC_PROXY_LISTEN, value: "0.0.0.0:50051"}
            - {name: RIGLOC_PROXY_CERT, value: /etc/rigloc/tls/proxy.pem}
            - {name: RIGLOC_PROXY_MONITOR, value: "0.0.0.0:8404"}
            - {name: RIGLOC_REPLICAS_DNS, value: rigloc-server-pods.rigloc.svc.cluster.local}
            - {name: RIGLOC_REPLICA_CA, value: /etc/rigloc/tls/ca.crt}
            - {name: RIGLOC_REPLICA_NAME, value: rigloc.fleet.example}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: monitor, containerPort: 8404}
          startupProbe:
            httpGet: {path: /healthz, port: monitor}
            periodSeconds: 1
            failureThreshold: 30
          readinessProbe:
            httpGet: {path: /healthz, port: monitor}
            periodSeconds: 2
          livenessProbe:
            httpGet: {path: /healthz, port: monitor}
            periodSeconds: 10
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          resources:
            requests: {cpu: 500m, memory: 128Mi}
            limits: {memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: config, mountPath: /etc/haproxy, readOnly: true}
            # proxy.pem: the certificate chain and its key in one file, as HAProxy loads it.
            - {name: tls, mountPath: /etc/rigloc/tls, readOnly: true}
      volumes:
        - name: config
          configMap: {name: rigloc-proxy}
        - name: tls
          secret: {secretName: rigloc-tls, defaultMode: 0440, optional: false}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: rigloc-proxy
  namespace: rigloc
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app.kubernetes.io/name: rigloc-proxy}
---
# What the fleet connects to.
apiVersion: v1
kind: Service
metadata:
  name: rigloc
  namespace: rigloc
spec:
  type: LoadBalancer
  selector: {app.kubernetes.io/name: rigloc-proxy}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rigloc-redis
  namespace: rigloc
  labels: {app.kubernetes.io/name: rigloc-redis, app.kubernetes.io/part-of: rigloc}
spec:
  # One Redis: losing it loses no session (they go on in memory; docs/ARCHITECTURE.md).
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: rigloc-redis}
  template:
    metadata:
      labels: {app.kubernetes.io/name: rigloc-redis, app.kubernetes.io/part-of: rigloc}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: redis
          image: localhost/rigloc-redis:dev
          # Sessions only: nothing to persist (a lost snapshot starts that vehicle fresh). The
          # password comes in a config file from the Secret (not in args or env, which `ps`
          # and the pod spec show).
          args: ["/etc/rigloc/redis/redis.conf", "--port", "6379", "--bind", "0.0.0.0", "--protected-mode", "no",
                 "--dir", "/data", "--save", "", "--appendonly", "no",
                 "--maxmemory", "900mb", "--maxmemory-policy", "volatile-ttl"]
          ports:
            - {name: redis, containerPort: 6379}
          startupProbe:
            tcpSocket: {port: redis}
            periodSeconds: 1
            failureThreshold: 30
          readinessProbe:
            tcpSocket: {port: redis}
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: redis}
            periodSeconds: 10
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: config, mountPath: /etc/rigloc/redis, readOnly: true}
      volumes:
        - name: data
          emptyDir: {}
        - name: config
          secret: {secretName: rigloc-redis, defaultMode: 0440, optional: false,
                   items: [{key: redis.conf, path: redis.conf}]}
---
apiVersion: v1
kind: Service
metadata:
  name: rigloc-redis
  namespace: rigloc
spec:
  selector: {app.kubernetes.io/name: rigloc-redis}
  ports:
    - {name: redis, port: 6379, targetPort: redis}
