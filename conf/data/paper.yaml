# Shards: <root>/<dataset>/<train_split>/*.tar (pipeline.preprocess output); the stage picks datasets.
root: outputs/shards
train_split: train
clip_frames: [12, 24]      # paper: 12-24 frames; one count per batch
stride_max: 2              # stride drawn from 1..min(stride_max, fit) (released: 1-8 by dataset)
crop_sizes: [[518, 518], [294, 518], [392, 518]]   # multiples of 14; one per batch (our choice)
zoom: [1.0, 1.25]          # cover-resize factor range before the random crop (our choice)
jitter:                    # sequence-consistent colour jitter (released SeqColorJitter values)
  enabled: true
  prob: 0.8
  brightness: 0.5
  contrast: 0.5
  saturation: 0.5
  hue: 0.1
max_tracks: null           # sparse tracks per clip: null = every track that survives the clip's visibility
                           # filter (the released loader keeps them all; padded per batch, the count goes to
                           # metrics.jsonl `track_counts`); N = a random subset of at most N (padded to N)
batch_size: 1              # clips per GPU (paper/released)
num_workers: 2             # loader workers per rank (= deterministic data lanes)
shuffle_buffer: 8          # raw samples per lane shuffle buffer
clips_per_window: 1        # clips cut from each decoded window (1: a fresh window per clip;
                           # k > 1 amortises decoding over k correlated clips, RESULTS-train.md §1)
worker_mode: process       # loader lanes in worker processes, or "thread": threads of the trainer
                           # process, no shared-memory hand-off (same batches)
sample: null               # null: shards must exist; see data/smoke.yaml
