# The race workers: one race slot per pod (--nthreads 1, one CPU requested), racebound
# preloaded (kernels warmed, version and model fingerprint checked against the
# gateway's). Scale with `kubectl scale deployment/racebound-worker --replicas=N`; a pod
# that dies loses nothing (the gateway runs its races again elsewhere).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: racebound-worker
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: worker
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: racebound
        app.kubernetes.io/component: worker
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      # in-flight races are run again elsewhere: a pod need not wait long to stop
      terminationGracePeriodSeconds: 30
      containers:
        - name: worker
          image: racebound:latest
          imagePullPolicy: IfNotPresent
          command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1",
                    "--preload", "racebound.server.runners.dask_preload", "--no-dashboard",
                    "--death-timeout", "120", "--memory-limit", "2GiB"]
          env:
            # the port of the worker's race stream, which the gateway connects to (one
            # worker per pod, so a fixed port cannot collide; 0 would pick any)
            - name: RACEBOUND_STREAM_PORT
              value: "8788"
          ports:
            - name: race-stream
              containerPort: 8788
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 2Gi
