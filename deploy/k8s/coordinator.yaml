# The coordinator: it forks nothing (`--workers`); the learner and actor workers take its
# runs' processes as jobs. The data dir is shared with the learner pods, which write run
# directories and checkpoints the coordinator reads: the claim must be ReadWriteMany (NFS,
# CephFS, EFS, Filestore...), or ReadWriteOnce with every strata pod on one node.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: strata-data
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 20Gi
---
apiVersion: v1
kind: Service
metadata:
  name: strata-coordinator
spec:
  selector:
    app.kubernetes.io/name: strata-coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: strata-coordinator
spec:
  replicas: 1
  # One registry writer at a time.
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: strata-coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: strata-coordinator
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
      # `strata up` stops every run with a checkpoint on SIGTERM.
      terminationGracePeriodSeconds: 60
      containers:
        - name: coordinator
          image: strata
          args:
            - up
            - --workers
            - --listen=0.0.0.0:50051
            - --data-dir=/data
            - --token-file=/etc/strata/token
          ports:
            - name: grpc
              containerPort: 50051
          env:
            # For the probes' `strata health`.
            - name: STRATA_TOKEN_FILE
              value: /etc/strata/token
          # grpc.health.v1 (with the token, which the kubelet's own gRPC probe cannot send).
          readinessProbe:
            exec:
              command: [/usr/local/bin/strata, health, --coordinator, "http://127.0.0.1:50051"]
            periodSeconds: 5
            timeoutSeconds: 5
          livenessProbe:
            exec:
              command: [/usr/local/bin/strata, health, --coordinator, "http://127.0.0.1:50051"]
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              memory: 1Gi
          volumeMounts:
            - name: data
              mountPath: /data
            - name: token
              mountPath: /etc/strata
              readOnly: true
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: strata-data
        - name: token
          secret:
            secretName: strata-token
