# python -m train.run [curriculum=paper|smoke] [stage=I|II|III] [model=giant|tiny] [data.root=PATH]
#                     [run_dir=PATH] [trainer.max_steps=N] [trainer.seed=N] ...
# torchrun --nproc-per-node=8 -m train.run ...   (DDP: NCCL on GPU, gloo on CPU)
defaults:
  - model: giant
  - data: paper
  - trainer: default
  - curriculum: paper
  - stage: null        # null: every stage of the curriculum in order; stage=I|II|III: that stage only
  - _self_

init: scratch          # weights of the first stage run: scratch | da3:PATH | official:PATH | PATH.safetensors
run_dir: outputs/train/${curriculum.name}-${oc.select:stage.name,all}   # no timestamp: the same command finds its checkpoints again

validation:
  enabled: true
  every: 0             # optimiser steps between validations (0: at stage ends only)
  split: validation    # <data.root>/<dataset>/<split>/*.tar of the stage's datasets
  num_clips: 16
  frames: 24
  size: [294, 518]

hydra:
  run:
    dir: ${run_dir}/hydra
  job:
    chdir: false
