# Actor workers in pods of their own (any node): they share no memory with a learner, so
# they stream transitions to it over gRPC and receive its policy the same way. Scale with
# `kubectl -n strata scale deployment strata-remote-actor --replicas=N` and start runs with
# as many actors as there are actor workers. Their job logs stay in the pod (`kubectl logs`
# has the worker's own output); `strata run logs` shows those of the learner pod.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: strata-remote-actor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: strata-remote-actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: strata-remote-actor
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
      terminationGracePeriodSeconds: 30
      containers:
        - name: actor
          image: strata
          args:
            - worker
            - --role=actor
            - --coordinator=http://strata-coordinator:50051
            - --data-dir=/data
          env:
            - name: STRATA_TOKEN
              valueFrom:
                secretKeyRef:
                  name: strata-token
                  key: token
          livenessProbe: &probe
            exec:
              command: [/usr/local/bin/strata, health, --coordinator, "http://strata-coordinator:50051"]
            initialDelaySeconds: 10
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 8
          readinessProbe: *probe
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          emptyDir: {}
