# Voluntary disruptions (node drains, upgrades) take one env-server at a time.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: env-server
  labels:
    app.kubernetes.io/part-of: hardline
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: env-server
