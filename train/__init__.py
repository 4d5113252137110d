"""Training: loader, losses, trainer, curriculum (entry point: `python -m train.run`).

run.py           Hydra entry (conf/train.yaml), torchrun-aware
config.py        Hydra config -> plain dict with the curriculum's stages (conf/stage/, conf/curriculum/)
data.py          build_loader: resampled WebDataset streams, mixing, deterministic lanes, restart position
clips.py         one clip from a shard window: frames, crop, re-anchoring, scale (pipeline.geometry)
targets.py       per-pixel targets on the training device: jitter, P0, dense tracks, translations, masks
losses.py        the loss terms, one function each
objective.py     the weighted total of a stage
optim.py         AdamW groups, warm-up + cosine, freezing by pattern
trainer.py       the loop: stages, DDP, accumulation, NaN guard, checkpoints, exact resume
checkpointing.py atomic checkpoints, keep-last-k, RNG state
distributed.py   process group from torchrun's environment
logs.py          metrics.jsonl / val.jsonl / console / optional TensorBoard
validate.py      held-out EPE, APD, depth AbsRel
sample_shards.py the smoke curriculum's built-in sample shards
metrics/         evaluation metrics (TAPVid-3D, WorldTrack, video depth, pose, deformation)
"""
