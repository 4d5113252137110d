# Kubeflow Training Operator PyTorchJob: 2 pods x 8 GPUs, the same torchrun line as SLURM
# (infra/torchrun_train.sh with c10d rendezvous at the master pod). Restarted pods resume from run_dir.
#   kubectl apply -f infra/k8s/pytorchjob.yaml
apiVersion: kubeflow.org/v1
kind: PyTorchJob
metadata:
  name: sm4rt-train
spec:
  runPolicy:
    backoffLimit: 10               # pods restarted after preemption resume from the last checkpoint
  pytorchReplicaSpecs:
    Master:
      replicas: 1
      restartPolicy: OnFailure
      template: &pod
        spec:
          containers:
            - name: pytorch
              image: sm4rt-platform:0.1.0
              command: ["bash", "-c"]
              # The operator sets MASTER_ADDR, MASTER_PORT, WORLD_SIZE (= pods) and RANK (= pod index).
              args:
                - >-
                  NNODES=$WORLD_SIZE NPROC_PER_NODE=8 RDZV_ENDPOINT=$MASTER_ADDR:$MASTER_PORT RDZV_ID=sm4rt-train
                  infra/torchrun_train.sh curriculum=paper run_dir=/data/runs/sm4rt data.root=/data/shards da3_weights=/data/weights/da3-giant.safetensors
              resources:
                limits: {nvidia.com/gpu: 8, cpu: "64", memory: 512Gi}
              volumeMounts:
                - {name: data, mountPath: /data}
                - {name: dshm, mountPath: /dev/shm}
          volumes:
            - name: data
              persistentVolumeClaim: {claimName: sm4rt-data}
            - name: dshm
              emptyDir: {medium: Memory}
    Worker:
      replicas: 1
      restartPolicy: OnFailure
      template: *pod
