# rigloc-server on Kubernetes: the map comes from a read-only volume; readiness and liveness use
# the standard gRPC health service (Kubernetes >= 1.24 grpc probes).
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
    spec:
      containers:
        - name: rigloc-server
          image: rigloc:latest
          # Plaintext inside the cluster (TLS with --tls-cert/--tls-key and --tokens from Secrets
          # is the next step of deploy/, not done yet).
          args: ["--map", "/maps/map.rlm", "--threads", "4", "--insecure"]
          ports:
            - {name: grpc, containerPort: 50051}
          readinessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 5
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 60
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: maps, mountPath: /maps, readOnly: true}
      volumes:
        - name: maps
          persistentVolumeClaim: {claimName: rigloc-maps}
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
