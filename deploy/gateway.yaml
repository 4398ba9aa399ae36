# The gateway: `racebound serve` with its races on the cluster. Clients connect to
# ws://racebound:8765/v1 inside the cluster (or through `kubectl port-forward
# service/racebound 8765`) with the token of the Secret below; it logs every sample to
# the store. Set your own token before applying.
apiVersion: v1
kind: Secret
metadata:
  name: racebound-token
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: gateway
type: Opaque
stringData:
  RACEBOUND_TOKEN: racebound-change-me
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: racebound-gateway
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: gateway
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: gateway
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: racebound
        app.kubernetes.io/component: gateway
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      # SIGTERM drains in-flight races (racebound serve --shutdown-timeout, 30 s default)
      terminationGracePeriodSeconds: 60
      containers:
        - name: gateway
          image: racebound:latest
          imagePullPolicy: IfNotPresent
          # tcp:// to the scheduler is plain: --insecure says so (the network policy
          # keeps everything but the gateway and the workers off the scheduler)
          command: ["racebound", "serve", "--host", "0.0.0.0", "--port", "8765",
                    "--cluster", "tcp://scheduler:8786", "--insecure"]
          ports:
            - name: racebound
              containerPort: 8765
          env:
            - name: RACEBOUND_STORE
              valueFrom:
                secretKeyRef:
                  name: racebound-store
                  key: RACEBOUND_STORE
            - name: RACEBOUND_TOKEN
              valueFrom:
                secretKeyRef:
                  name: racebound-token
                  key: RACEBOUND_TOKEN
          # /healthz answers 503 while the server starts, waits for its store or drains;
          # no liveness probe: a store that is down a while must not restart the gateway
          readinessProbe:
            httpGet:
              path: /healthz
              port: racebound
            periodSeconds: 10
            timeoutSeconds: 5
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 4Gi
---
apiVersion: v1
kind: Service
metadata:
  name: racebound
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: gateway
spec:
  selector:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: gateway
  ports:
    - name: racebound
      port: 8765
      targetPort: racebound
