# The learner's PolicyService (WatchPolicy, GetPolicy, Act): actors that follow
# the learned policy, evaluators, `stride query`. https://learner:50052 in the
# namespace.
apiVersion: v1
kind: Service
metadata:
  name: learner
  labels:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: learner
spec:
  selector:
    app.kubernetes.io/name: stride
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
