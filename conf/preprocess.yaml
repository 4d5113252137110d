# python -m pipeline.preprocess dataset=<name> [overrides]
defaults:
  - dataset: kubric
  - _self_

output_dir: outputs/shards      # shards, manifest.json and report.json go to <output_dir>/<dataset>/
num_workers: 2                  # parallel conversion tasks (local Ray CPUs); 0 = in-process, no Ray
limit: null                     # convert only the first N scenes (in the stable scene order)
progress: true

resolution:
  long_side: 518                # samples are resized so the long side is this ...
  multiple: 14                  # ... and both sides are multiples of the ViT patch

shard:
  max_samples: 32               # samples per tar (and scenes per conversion task)
  jpeg_quality: 95

ray:
  address: null                 # null: a local Ray; "auto" or ray://host:10001: a running cluster
  cpus_per_task: 1
  max_retries: 3                # re-runs of a task whose worker died (OOM, preemption)
  object_store_memory: null     # bytes for a local Ray; null = Ray's default (30% of RAM)
  log_to_driver: false

hydra:
  run:
    dir: ${output_dir}/logs/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
