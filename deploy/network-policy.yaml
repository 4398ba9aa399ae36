# Who may talk to whom. A Dask scheduler runs any code a client sends it and its tcp://
# is not encrypted, so only racebound's gateway and workers reach it; only the gateway
# reaches the store. Clients reach the gateway (its token guards it). These take effect
# where the cluster's network plugin enforces NetworkPolicy (most do; check yours).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: racebound-scheduler
  labels:
    app.kubernetes.io/part-of: racebound
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: scheduler
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: racebound
              app.kubernetes.io/component: gateway
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: racebound
              app.kubernetes.io/component: worker
      ports:
        - port: 8786
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: racebound-worker
  labels:
    app.kubernetes.io/part-of: racebound
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: worker
  policyTypes: ["Ingress"]
  # the scheduler, the other workers and the gateway's Dask client (any worker port:
  # a worker listens on a random one), and the gateway's race streams (port 8788)
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: racebound
              app.kubernetes.io/component: scheduler
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: racebound
              app.kubernetes.io/component: worker
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: racebound
              app.kubernetes.io/component: gateway
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: racebound-store
  labels:
    app.kubernetes.io/part-of: racebound
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/part-of: racebound
      app.kubernetes.io/component: store
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: racebound
              app.kubernetes.io/component: gateway
      ports:
        - port: 5432
