# hardline on Kubernetes: env-servers behind a headless Service, agents as a Job
# (docker/README.md). `kubectl apply -k docker/k8s/base`, or the TLS overlay.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: hardline
resources:
  - namespace.yaml
  - auth-secret.yaml
  - env-server.yaml
  - service.yaml
  - pdb.yaml
  - agent-job.yaml
