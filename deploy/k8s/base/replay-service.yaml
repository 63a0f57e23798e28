# Headless: no virtual IP, one DNS name per shard pod, replay-<i>.replay
# (replay-<i>.replay.<namespace>.svc.cluster.local). Clients pick a shard by
# name: the learner reads from every shard, a remote actor writes to one.
apiVersion: v1
kind: Service
metadata:
  name: replay
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: replay
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: replay
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
