# @package _global_
# Tiny model, all three stages on the built-in sample shards, a couple of minutes on 2 CPU cores.
defaults:
  - override /model: tiny
  - override /data: smoke

init: scratch               # a tiny random model on the sample: no DA3 file exists for it ...
allow_random_frozen: true   # ... so stages I/II freeze a random trunk on purpose (a test of the code paths)

curriculum:
  name: smoke
  stages: [I, II, III]
  overrides:
    I: {epochs: 2, episodes_per_epoch: 4}
    II: {epochs: 1, episodes_per_epoch: 4, datasets: {kubric: 1.0}}
    III: {epochs: 1, episodes_per_epoch: 4, datasets: {kubric: 1.0}}

trainer:
  checkpoint_every: 4
  log_every: 1
  threads: 2

validation:
  num_clips: 1
  frames: 6
  size: [56, 56]
