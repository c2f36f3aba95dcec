# One training run over every env-server the headless Service lists when it starts. Run
# folders go to /runs: an emptyDir here (lost with the pod); mount a PersistentVolumeClaim to
# keep them. The init container waits until the name answers with a serving server.
apiVersion: batch/v1
kind: Job
metadata:
  name: agent-train
  labels:
    app.kubernetes.io/name: agent
    app.kubernetes.io/part-of: hardline
spec:
  backoffLimit: 0
  ttlSecondsAfterFinished: 86400
  template:
    metadata:
      labels:
        app.kubernetes.io/name: agent
        app.kubernetes.io/part-of: hardline
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        fsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      initContainers:
        - name: wait-for-env-servers
          image: hardline/agent:dev
          imagePullPolicy: IfNotPresent
          command: ["/usr/local/bin/env-health"]
          args:
            - dns:///env-server.hardline.svc.cluster.local:50051
            - --wait-ms=300000
          resources:
            requests:
              cpu: 10m
              memory: 16Mi
            limits:
              memory: 64Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      containers:
        - name: agent
          image: hardline/agent:dev
          imagePullPolicy: IfNotPresent
          args:
            - train
            - --env=hazard-point-v0
            - --algo=ppo-lag
            - --cost-limit=2
            - --steps=200000
            - --num-envs=16
            - --server=dns:///env-server.hardline.svc.cluster.local:50051
            - --out=/runs/hazard-point-ppo-lag
            # A restarted pod replaces its partial run (agent train cannot resume yet).
            - --overwrite
          env:
            - name: HARDLINE_TOKEN
              valueFrom:
                secretKeyRef:
                  name: env-server-auth
                  key: agent-token
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        - name: runs
          emptyDir: {}
