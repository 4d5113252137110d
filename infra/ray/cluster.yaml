# Ray autoscaler config for preprocessing on your own machines (`provider: local`): the head and
# the workers run the project's image; raw data and output live on storage every node mounts.
#   ray up infra/ray/cluster.yaml        then, from the checkout:
#   ray job submit --address http://<head_ip>:8265 --working-dir . -- \
#       python -m pipeline.preprocess dataset=kubric dataset.root=/mnt/data/kubric output_dir=/mnt/data/shards ray.address=auto
cluster_name: sm4rt-preprocess
max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: local
  head_ip: 10.0.0.1                 # replace with your head node
  worker_ips: [10.0.0.2, 10.0.0.3]  # replace with your worker nodes

auth:
  ssh_user: ubuntu

docker:
  image: sm4rt-platform:0.1.0       # infra/docker/Dockerfile
  container_name: sm4rt
  pull_before_run: false
  run_options:
    - --shm-size=16g                # Ray's object store lives in /dev/shm
    - -v /mnt/data:/mnt/data        # raw datasets and shard output, shared by all nodes

head_start_ray_commands:
  - ray stop
  # The head schedules no conversion tasks itself (num-cpus 0): it runs the driver and the dashboard.
  - ray start --head --port=6379 --dashboard-host=0.0.0.0 --num-cpus=0 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  # One conversion task per CPU (ray.cpus_per_task=1); about 1 GB of memory per task at 518x518.
  - ray start --address=$RAY_HEAD_IP:6379
