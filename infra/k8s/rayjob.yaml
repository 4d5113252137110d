# KubeRay RayJob (KubeRay >= 1.1.1): one preprocessing run on a cluster made for it and torn down after.
#   kubectl apply -f infra/k8s/rayjob.yaml
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: sm4rt-preprocess-kubric
spec:
  entrypoint: >-
    python -m pipeline.preprocess dataset=kubric dataset.root=/data/kubric output_dir=/data/shards
    ray.address=auto shard.max_samples=32 ray.max_retries=3
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  activeDeadlineSeconds: 86400
  submissionMode: K8sJobMode
  rayClusterSpec:
    rayVersion: "2.60.0"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"               # the head only runs the driver
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: sm4rt-platform:0.1.0
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              volumeMounts:
                - {name: data, mountPath: /data}
                - {name: dshm, mountPath: /dev/shm}
          volumes:
            - name: data
              persistentVolumeClaim: {claimName: sm4rt-data}
            - name: dshm
              emptyDir: {medium: Memory}
    workerGroupSpecs:
      - groupName: cpu-workers
        replicas: 4
        minReplicas: 1
        maxReplicas: 16
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: sm4rt-platform:0.1.0
                resources:           # 16 tasks per pod at ~1 GB each, plus the object store
                  requests: {cpu: "16", memory: 32Gi}
                  limits: {cpu: "16", memory: 32Gi}
                volumeMounts:
                  - {name: data, mountPath: /data}
                  - {name: dshm, mountPath: /dev/shm}
            volumes:
              - name: data
                persistentVolumeClaim: {claimName: sm4rt-data}
              - name: dshm
                emptyDir: {medium: Memory}
