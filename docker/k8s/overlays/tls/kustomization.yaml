# The base with TLS on both env-server listeners. Needs two Secrets made outside kustomize
# (by cert-manager, or `kubectl create secret`):
#   env-server-tls: tls.crt, tls.key (a certificate naming env-server.hardline.svc.cluster.local:
#                   agents dial the pods' addresses and check the name they resolved)
#   env-server-ca:  ca.crt, the CA the agents trust
# kubelet's gRPC probes speak plaintext only, so the probes become exec probes of env-health
# over TLS.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
patches:
  - target:
      kind: Deployment
      name: env-server
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --tls-cert=/etc/hardline/tls/tls.crt
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --tls-key=/etc/hardline/tls/tls.key
      - op: add
        path: /spec/template/spec/containers/0/volumeMounts/-
        value:
          name: tls
          mountPath: /etc/hardline/tls
          readOnly: true
      - op: add
        path: /spec/template/spec/volumes/-
        value:
          name: tls
          secret:
            secretName: env-server-tls
      - op: replace
        path: /spec/template/spec/containers/0/readinessProbe
        value:
          exec:
            command:
              - /usr/local/bin/env-health
              - https://127.0.0.1:50051
              - --tls-ca=/etc/hardline/tls/ca.crt
              - --tls-server-name=env-server.hardline.svc.cluster.local
          periodSeconds: 5
          timeoutSeconds: 3
          failureThreshold: 2
      - op: replace
        path: /spec/template/spec/containers/0/livenessProbe
        value:
          exec:
            command:
              - /usr/local/bin/env-health
              - https://127.0.0.1:50051
              - --tls-ca=/etc/hardline/tls/ca.crt
              - --tls-server-name=env-server.hardline.svc.cluster.local
          initialDelaySeconds: 5
          periodSeconds: 10
          timeoutSeconds: 3
          failureThreshold: 3
  - target:
      kind: Job
      name: agent-train
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --tls-ca=/etc/hardline/ca/ca.crt
      - op: add
        path: /spec/template/spec/containers/0/volumeMounts/-
        value:
          name: ca
          mountPath: /etc/hardline/ca
          readOnly: true
      - op: add
        path: /spec/template/spec/initContainers/0/args/-
        value: --tls-ca=/etc/hardline/ca/ca.crt
      - op: add
        path: /spec/template/spec/initContainers/0/volumeMounts
        value:
          - name: ca
            mountPath: /etc/hardline/ca
            readOnly: true
      - op: add
        path: /spec/template/spec/volumes/-
        value:
          name: ca
          secret:
            secretName: env-server-ca
