# A learner worker with two actor workers beside it: the three containers share an
# in-memory /dev/shm and iceoryx2 root, so the actors find themselves in the learner's
# shared-memory domain and send transitions over shared memory. The learner also serves
# gRPC transition streams, on the pod's address, for the remote actors. Scale the pod for
# more concurrent runs (one learner each).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: strata-learner
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: strata-learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: strata-learner
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: strata
          args:
            - worker
            - --role=learner
            - --coordinator=http://strata-coordinator:50051
            - --data-dir=/data
            - --transitions-listen=0.0.0.0:50052
            - --advertise=$(POD_IP)
          ports:
            - name: transitions
              containerPort: 50052
          env: &worker-env
            - name: POD_IP
              valueFrom:
                fieldRef:
                  fieldPath: status.podIP
            - name: STRATA_TOKEN
              valueFrom:
                secretKeyRef:
                  name: strata-token
                  key: token
          # The worker is up while it reaches the coordinator's grpc.health.v1.
          livenessProbe: &worker-probe
            exec:
              command: [/usr/local/bin/strata, health, --coordinator, "http://strata-coordinator:50051"]
            initialDelaySeconds: 10
            periodSeconds: 15
            timeoutSeconds: 5
            failureThreshold: 8
          readinessProbe: *worker-probe
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 4Gi
          volumeMounts: &worker-volumes
            - name: data
              mountPath: /data
            - name: shm
              mountPath: /dev/shm
            - name: iceoryx2
              mountPath: /tmp/iceoryx2
        - name: actor-0
          image: strata
          args: &actor-args
            - worker
            - --role=actor
            - --coordinator=http://strata-coordinator:50051
            - --data-dir=/data
          env: *worker-env
          livenessProbe: *worker-probe
          readinessProbe: *worker-probe
          resources: &actor-resources
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              memory: 2Gi
          volumeMounts: *worker-volumes
        - name: actor-1
          image: strata
          args: *actor-args
          env: *worker-env
          livenessProbe: *worker-probe
          readinessProbe: *worker-probe
          resources: *actor-resources
          volumeMounts: *worker-volumes
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: strata-data
        # The shared-memory pools of the run (a few MB per actor at the default sizes).
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 512Mi
        - name: iceoryx2
          emptyDir:
            medium: Memory
            sizeLimit: 16Mi
