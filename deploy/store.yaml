# The sample store: one PostgreSQL on a persistent volume, reached as `store:5432`.
# Only the gateway writes to it (deploy/network-policy.yaml). Change the password in
# the Secret (both fields) before applying on a shared cluster.
apiVersion: v1
kind: Secret
metadata:
  name: racebound-store
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: store
type: Opaque
stringData:
  POSTGRES_USER: racebound
  POSTGRES_PASSWORD: racebound-change-me
  POSTGRES_DB: racebound
  # what the gateway's `racebound serve` reads (RACEBOUND_STORE, docs/farm.md)
  RACEBOUND_STORE: postgresql://racebound:racebound-change-me@store:5432/racebound
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: racebound-store-data
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: store
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 10Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: racebound-store
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: store
spec:
  replicas: 1
  # one pod on a ReadWriteOnce volume: the old pod stops before the new one starts
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: store
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: racebound
        app.kubernetes.io/component: store
    spec:
      containers:
        - name: postgres
          image: postgres:15
          ports:
            - name: postgres
              containerPort: 5432
          envFrom:
            - secretRef:
                name: racebound-store
          env:
            # a subdirectory: a fresh volume's root holds lost+found, which initdb refuses
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
          readinessProbe:
            exec:
              command: ["sh", "-c", "pg_isready -U \"$POSTGRES_USER\" -d \"$POSTGRES_DB\""]
            periodSeconds: 5
            timeoutSeconds: 5
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: data
              mountPath: /var/lib/postgresql/data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: racebound-store-data
---
apiVersion: v1
kind: Service
metadata:
  name: store
  labels:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: store
spec:
  selector:
    app.kubernetes.io/part-of: racebound
    app.kubernetes.io/component: store
  ports:
    - name: postgres
      port: 5432
      targetPort: postgres
