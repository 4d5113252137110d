"""Validation on held-out shards: dense-track EPE and APD against the identity-motion baseline,
depth AbsRel (train.metrics). Runs on rank 0 with fixed clips (no augmentation)."""
from __future__ import annotations

import numpy as np
import torch

from pipeline import shards as shard_io

from . import targets
from .clips import ClipSpec, collate, make_clip
from .metrics import video_depth
from .metrics.worldtrack import apd_epe


def val_batches(shards, num_clips: int, frames: int, height: int, width: int, max_tracks: int = 1024):
    """The first `num_clips` windows of the shards as single-clip batches (centre crops)."""
    spec = ClipSpec(frames, height, width)
    for i, sample in enumerate(shard_io.iter_samples(shards)):
        if i >= num_clips:
            break
        clip = make_clip(sample, spec, np.random.default_rng(i), {"max_tracks": max_tracks}, augment=False)
        yield {k: torch.from_numpy(np.asarray(v)) for k, v in collate([clip], frames, height, width, max_tracks).items()}


@torch.no_grad()
def evaluate(model, batches, device) -> dict:
    """Means over the clips of: epe / apd (dense clips, frames 1..S-1, valid pixels), epe_identity
    (the static baseline: every point stays at P0), the same two over moving pixels (epe_fg,
    epe_identity_fg), depth abs_rel (median-aligned)."""
    was_training = model.training
    model.eval()
    rows = []
    for batch in batches:
        tg = targets.prepare(batch, device, jitter=False)
        out = model(tg["images"], points0=tg["points0"])
        row = {"abs_rel": video_depth(out["depth"][0].float().cpu().numpy(), tg["depth"][0].cpu().numpy(),
                                      alignment="median")["abs_rel"]}
        if bool(tg["has_dense"][0]):
            valid = tg["valid"][0, 0].cpu().numpy()
            gt = tg["tracks"][0, 1:].cpu().numpy()[:, valid]
            pred = out["tracks"][0, 1:].float().cpu().numpy()[:, valid]
            p0 = np.broadcast_to(tg["points0"][0].cpu().numpy()[valid], gt.shape)
            m = apd_epe(gt, pred)
            row.update(epe=m["epe"], apd=m["apd"], epe_identity=apd_epe(gt, p0)["epe"])
            fg = tg["fg"][0].cpu().numpy()[valid]
            if fg.any():  # moving pixels only (WorldTrack's "dynamic" split)
                row.update(epe_fg=apd_epe(gt[:, fg], pred[:, fg])["epe"], epe_identity_fg=apd_epe(gt[:, fg], p0[:, fg])["epe"])
        rows.append(row)
    model.train(was_training)
    keys = sorted({k for r in rows for k in r})
    return {k: float(np.nanmean([r[k] for r in rows if k in r])) for k in keys} | {"clips": len(rows)}
