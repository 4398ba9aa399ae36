# The Dask scheduler, reached as `scheduler:8786` by the workers and the gateway. It runs
# whatever code a client sends it: the Service is ClusterIP only, and
# deploy/network-policy.yaml admits only racebound's gateway and workers.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: racebound-scheduler
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: scheduler
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: scheduler
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: racebound
        app.kubernetes.io/component: scheduler
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: scheduler
          image: racebound:latest
          imagePullPolicy: IfNotPresent
          # the image has no bokeh, so no dashboard
          command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
          ports:
            - name: dask
              containerPort: 8786
          readinessProbe:
            tcpSocket:
              port: dask
            periodSeconds: 5
          livenessProbe:
            tcpSocket:
              port: dask
            initialDelaySeconds: 30
            periodSeconds: 20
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
  name: scheduler
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: scheduler
spec:
  selector:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: scheduler
  ports:
    - name: dask
      port: 8786
      targetPort: dask
