# python -m train.evaluate ckpt=<checkpoint | none> [data=<shards>] [key=value ...]  (see evaluation/evaluate.py)
# python -m train.evaluate benchmark=<name> benchmark.root=<release> [ckpt=...|predictions=<dir>] out=<dir>  (evaluation/benchmarks/)
benchmark: null         # a conf/benchmark/<name>.yaml (loaded under this key; benchmark.<switch>=... overrides it)
predictions: null       # with benchmark=: score these stored predictions (any method's) instead of running ckpt
ckpt: ???               # (optional with benchmark= and predictions=) platform .safetensors | trainer step-*.pt | run folder | released sm4rt.pt | none (random weights)
model: giant            # config for ckpt=none, step-*.pt and the released file (tiny for smoke tests)
data: null              # shards: a folder (searched for .tar), a .tar; null = the built-in sample's validation shards
sample:                 # the built-in sample (data=null), made under root on first use (as the smoke trainer's)
  root: outputs/smoke_shards
  dataset: kubric
  long_side: 112
  splits: {train: 4, validation: 1}
  num_frames: 24
  seed: 0
  height: 128
  width: 128
out: outputs/evaluate   # evaluation.json and evaluation.md go here
device: auto
frames: 24              # the clip: first N frames of each window (null = all); Kubric-Rigid is 24 frames
max_samples: null       # only the first N videos
num_tracks: 2048        # TAPVid-3D / WorldTrack query pixels per video (fixed random draw of valid frame-0 pixels)
occlusion_tolerance: 0.03   # depth-test visibility: visible if z <= (1 + tol) * depth map
scaling: median         # TAPVid-3D scale alignment (median | per_trajectory | mean | none | ...)
seed: 0
grouping:               # also score "(adaptive)": HDBSCAN grouping of the weights (model/grouping.py)
  enabled: true
  eps: 0.005
  min_samples: 50
  min_cluster_size: 500
  revert_threshold: null
  backend: auto
  fit_points: null
plan:                   # before the model runs on a GPU, plan its forward pass of the largest clip: the benchmark's largest video (conf/plan.yaml benchmarks), or without benchmark= the shards' (their meta.json) (model/memory_plan.py)
  check: true           # false: skip the check
  gpu: null             # null: the visible GPU; a name of conf/gpus.yaml (e.g. rtx5880) checks against it on any machine
  memory_gib: null      # check against this much GPU memory instead (tests)
