# strata on Kubernetes: `kubectl apply -k deploy/k8s` (README, "Kubernetes").
#
#   coordinator      Deployment + Service + PersistentVolumeClaim (the data dir: registry,
#                    run directories, checkpoints, logs), `strata up --workers`
#   learner          a pod of a learner worker and two actor workers that share an in-memory
#                    /dev/shm and iceoryx2 root (transitions over shared memory)
#   remote-actor     actor workers in pods of their own, scaled horizontally, streaming to
#                    the learner over gRPC
#
# Every RPC needs the token in the Secret `strata-token` (key `token`), which you create:
#   kubectl create namespace strata
#   kubectl -n strata create secret generic strata-token --from-literal=token=$(openssl rand -hex 32)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: strata
labels:
  - pairs:
      app.kubernetes.io/part-of: strata
resources:
  - namespace.yaml
  - coordinator.yaml
  - learner.yaml
  - remote-actor.yaml
images:
  # Point this at your registry: `kustomize edit set image strata=registry.example/strata:1`.
  - name: strata
    newName: strata
    newTag: latest
