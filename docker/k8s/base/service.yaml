# Headless: the name env-server.hardline.svc.cluster.local answers one A record per ready pod,
# which `agent --server dns:///env-server.hardline.svc.cluster.local:50051` spreads over.
apiVersion: v1
kind: Service
metadata:
  name: env-server
  labels:
    app.kubernetes.io/name: env-server
    app.kubernetes.io/part-of: hardline
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: env-server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
