# env-servers: stateless replicas (a handle lives on the pod that made it, so agents spread
# their instances over every pod the headless Service lists). Only ready pods are listed:
# the readiness probe (grpc.health.v1) gates discovery.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: env-server
  labels:
    app.kubernetes.io/name: env-server
    app.kubernetes.io/part-of: hardline
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: env-server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: env-server
        app.kubernetes.io/part-of: hardline
    spec:
      automountServiceAccountToken: false
      # SIGTERM drains: NOT_SERVING and no new handles for --drain-delay-ms (readiness drops the
      # pod from the Service), then GOAWAY to every client; in-flight calls get --shutdown-grace-ms.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: env-server
          image: hardline/env-server:dev
          imagePullPolicy: IfNotPresent
          args:
            - --grpc-addr=0.0.0.0:50051
            - --http-addr=0.0.0.0:8080
            - --auth-tokens=/etc/hardline/auth/tokens
            - --drain-delay-ms=5000
            - --shutdown-grace-ms=20000
            - --max-instances=4096
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: http
              containerPort: 8080
              protocol: TCP
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 5
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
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
            - name: auth
              mountPath: /etc/hardline/auth
              readOnly: true
      volumes:
        - name: auth
          secret:
            secretName: env-server-auth
            items:
              - key: tokens
                path: tokens
