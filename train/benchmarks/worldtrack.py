"""WorldTrack (St4RTrack's world-coordinate tracking benchmark): reader, protocol, scorer.

The release (St4RTrack README, "Evaluation Benchmarks"; Google Drive) unpacks to
``<root>/{adt_mini, ds_mini, po_mini, pstudio_mini, tum}/*.npz``; the four trajectory sets
are the paper's ADT / DS / PO / PStudio columns (SM4RT paper, Table "world-coordinate tracking",
``tab:worldtrack``). Each ``.npz`` is the TAPVid-3D schema as St4RTrack's builders write it
(``data/construct_po_bench.py``, ``data/construct_ds_bench.py``: ``np.savez_compressed`` of
``images_jpeg_bytes`` (list of JPEG bytes -> ``|S`` array), ``tracks_XYZ`` (T, N, 3) camera
frame, ``fx_fy_cx_cy`` (4,), ``visibility`` (T, N), ``extrinsics_w2c`` (T, 4, 4), and for
PO/DS a ``depth_map`` that tracking never reads). There is no ``queries_xyt`` in PO/DS files
and no split list: St4RTrack scores every ``*.npz`` of a folder.

The protocol is St4RTrack's ``dust3r/track_eval.py:eval_tapvid3d`` with
``dust3r/datasets/tapvid3d.py:load_npz_data`` (read at zhaoliangzhang/St4RTrack @ 0a4ebfd, the
official code unchanged since HavenFeng's c0adf08; the same steps are in
Luo-Yihang/4RC ``eval/track/track_eval.py``), reimplemented here:

* the first ``num_frames`` = 64 frames of the file (``--num_frames 64``, ``scripts_run/eval.sh``)
  and of the prediction (sliced here, so a longer prediction is fine);
* world = the frame-0 camera (extrinsics re-based ``w2c_t <- w2c_t inv(w2c_0)``; PStudio has
  none, world = camera);
* queries = the tracks visible in frame 0; a sequence with none is skipped (``continue``):
  it enters no average;
* a dense prediction is read at the queries' frame-0 pixels (projection ``x / (z + 1e-8) f + c``
  with the file's intrinsics, rescaled to the prediction's size, out-of-bounds queries dropped
  from GT and prediction, pixel ``[int(v), int(u)]``: truncation);
* every (t, query) counts, occluded frames included; APD over {0.1, 0.3, 0.5, 1.0} m (<=), EPE;
* Dynamic = GT path length over the frames > 0.01 m, the alignment refitted on those tracks;
* per subset: means over sequences skipping NaN; **the Dynamic EPE sum is divided by the number
  of sequences with a valid all-points EPE** (St4RTrack's ``cnt_epe``).

St4RTrack computes ``global``, ``per_traj`` and ``sim3_closed`` for All and refits
``sim3_closed`` and ``global`` on the dynamic tracks; it *returns* ``final_global`` (All) and
``final_sim3_closed_dyn`` (Dynamic). The SM4RT table's Dynamic column uses Global as well (see
``dynamic_alignment`` in ``conf/benchmark/worldtrack.yaml``): both are computed and stored.

Predictions: ``<predictions>/<subset>/<file stem>.npz``, float arrays, one of

* ``pointmap_tracks_world`` (T, H, W, 3): dense world tracks of the frame-0 pixels at any
  resolution (St4RTrack's own prediction, ``pts3d1`` stacked over frames); sampled as above;
* ``tracks_world`` (T, N, 3): the world position of every one of the file's N tracks
  (``tracks_XYZ`` order); only the frame-0-visible ones are read (the others may hold anything,
  NaN included). St4RTrack's ``is_filtered_tracks`` path: no out-of-bounds filter.

World frame of a prediction = the frame-0 camera, OpenCV axes (x right, y down, z forward),
any scale (the alignment fixes it); T >= min(64, frames in the file).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from train.metrics.tapvid3d import _decode_jpeg, _restricted_object_member
from train.metrics.worldtrack import (
    ALIGNMENT_LABELS,
    ALIGNMENTS,
    THRESHOLDS,
    aggregate_worldtrack,
    project_st4rtrack,
    sample_dense_at_uv,
    worldtrack,
    worldtrack_gt_from_tapvid3d,
)

# Release folder -> the paper's column name (Table tab:worldtrack), in the paper's order.
SUBSETS = {"adt_mini": "ADT", "ds_mini": "DS", "po_mini": "PO", "pstudio_mini": "PStudio"}
DENSE_KEY, SPARSE_KEY = "pointmap_tracks_world", "tracks_world"
METRIC_KEYS = (
    ["apd", "epe", "apd_dynamic", "epe_dynamic"]
    + [f"pts_within_{d}" for d in THRESHOLDS]
    + [f"pts_within_{d}_dynamic" for d in THRESHOLDS]
)


class NoQueries(ValueError):
    """No track is visible in frame 0: St4RTrack skips the sequence (it enters no average)."""


@dataclass
class WorldTrackSequence:
    """Ground truth of one sequence, cut to the protocol's first frames."""

    name: str
    tracks_world: np.ndarray  # (T, M, 3) float64, the M frame-0-visible tracks, frame-0 camera
    query: np.ndarray  # (N,) bool, visible in frame 0
    query_uv: np.ndarray  # (M, 2) frame-0 pixel (u, v) of the queries at the file's resolution
    image_hw: tuple[int, int]  # (H, W) of the file's frames
    num_tracks: int  # N in the file
    frames_in_file: int
    images: np.ndarray | None = None  # (T, H, W, 3) RGB uint8 when decoded

    @property
    def num_frames(self) -> int:
        return int(self.tracks_world.shape[0])


def natural_key(name: str):
    """St4RTrack lists files with ``natsort``: numbers inside names compare as numbers."""
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]


def list_sequences(root, subset: str) -> list[Path]:
    """Every ``*.npz`` of ``<root>/<subset>/`` in natural order (FileNotFoundError if no folder)."""
    folder = Path(root) / subset
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: subset folder missing from the WorldTrack release")
    return sorted(folder.glob("*.npz"), key=lambda p: natural_key(p.name))


def read_sequence(path, num_frames: int | None = 64, decode_images: bool = False,
                  allow_restricted_unpickle: bool = False) -> WorldTrackSequence:
    """Read one release file as St4RTrack's ``load_npz_data`` does (never with pickle)."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        for required in ("images_jpeg_bytes", "tracks_XYZ", "fx_fy_cx_cy", "visibility"):
            if required not in keys:
                raise KeyError(f"{path.name}: missing {required!r} (has {sorted(keys)})")
        cam = np.asarray(z["tracks_XYZ"])
        vis = np.asarray(z["visibility"]).astype(bool)
        intr = np.asarray(z["fx_fy_cx_cy"], dtype=np.float64).reshape(-1)
        w2c = np.asarray(z["extrinsics_w2c"], dtype=np.float64) if "extrinsics_w2c" in keys else None
        try:
            jpegs = z["images_jpeg_bytes"]
        except ValueError as err:  # an object array: needs pickle
            if not allow_restricted_unpickle:
                raise ValueError(f"{path.name}: images_jpeg_bytes is a pickled object array; not "
                                 "loaded (set allow_restricted_unpickle=true for a numpy-only "
                                 "unpickler)") from err
            jpegs = _restricted_object_member(path, "images_jpeg_bytes")
    frames = len(jpegs)
    if cam.ndim != 3 or cam.shape[-1] != 3 or vis.shape != cam.shape[:2] or intr.shape != (4,):
        raise ValueError(f"{path.name}: inconsistent shapes tracks_XYZ {cam.shape}, visibility "
                         f"{vis.shape}, fx_fy_cx_cy {intr.shape}")
    if cam.shape[0] != frames or (w2c is not None and w2c.shape != (frames, 4, 4)):
        raise ValueError(f"{path.name}: {frames} frames but tracks_XYZ {cam.shape}, extrinsics "
                         f"{None if w2c is None else w2c.shape}")
    if not np.isfinite(cam).all() or not np.isfinite(intr).all():
        raise ValueError(f"{path.name}: non-finite ground truth")
    t = frames if num_frames is None else min(num_frames, frames)
    first = _decode_jpeg(bytes(jpegs[0]))
    images = None
    if decode_images:
        images = np.stack([first] + [_decode_jpeg(bytes(j)) for j in jpegs[1:t]])
    world, query = worldtrack_gt_from_tapvid3d(cam, vis, w2c, num_frames=t)
    uv = project_st4rtrack(cam[0, query], intr)
    return WorldTrackSequence(name=path.stem, tracks_world=world, query=query, query_uv=uv,
                              image_hw=tuple(first.shape[:2]), num_tracks=int(cam.shape[1]),
                              frames_in_file=frames, images=images)


def check_prediction(seq: WorldTrackSequence, arrays: Mapping[str, np.ndarray]) -> str:
    """Raise ValueError(reason) for a malformed prediction; return the key that will be read."""
    present = [k for k in (DENSE_KEY, SPARSE_KEY) if k in arrays]
    if len(present) != 1:
        raise ValueError(f"prediction must hold exactly one of {DENSE_KEY!r} (T,H,W,3) or "
                         f"{SPARSE_KEY!r} (T,N,3); has {sorted(arrays)}")
    key = present[0]
    a = arrays[key]
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{key}: dtype {a.dtype}, expected a float array")
    want = "(T, H, W, 3)" if key == DENSE_KEY else f"(T, {seq.num_tracks}, 3)"
    ok = a.ndim == 4 and a.shape[-1] == 3 if key == DENSE_KEY else a.shape[1:] == (seq.num_tracks, 3)
    if not ok or a.ndim not in (3, 4):
        raise ValueError(f"{key}: shape {a.shape}, expected {want}")
    if a.shape[0] < seq.num_frames:
        raise ValueError(f"{key}: {a.shape[0]} frames, the protocol needs the first {seq.num_frames}")
    return key


def protocol_tracks(seq: WorldTrackSequence, arrays: Mapping[str, np.ndarray]):
    """(gt, pred) (T, M', 3) float64 of the scored queries, and the number dropped out of bounds."""
    key = check_prediction(seq, arrays)
    t = seq.num_frames
    if seq.tracks_world.shape[1] == 0:
        raise NoQueries(f"{seq.name}: no track visible in frame 0 (St4RTrack skips it)")
    if key == SPARSE_KEY:
        pred = np.asarray(arrays[key][:t][:, seq.query], dtype=np.float64)
        gt, dropped = seq.tracks_world, 0
    else:
        pred, keep = sample_dense_at_uv(np.asarray(arrays[key][:t]), seq.query_uv, seq.image_hw)
        gt, dropped = seq.tracks_world[:, keep], int((~keep).sum())
    if not np.isfinite(pred).all():
        raise ValueError("prediction has NaN/inf at scored points")
    return gt, pred, dropped
    if pred.shape[1] == 0:
        raise ValueError("no query falls inside the prediction's image")
    return gt, pred, dropped


def score_sequence(seq: WorldTrackSequence, arrays: Mapping[str, np.ndarray],
                   alignments: Sequence[str] = ("global", "sim3_closed", "per_traj"),
                   dynamic_threshold: float = 0.01, seed: int = 0) -> dict:
    """One sequence's JSON-able record: per alignment, All and Dynamic (refit with the same one).

    A sequence without frame-0-visible tracks gets ``skipped`` and NaN metrics, which no
    average counts (St4RTrack's ``continue``). Bad predictions raise ValueError(reason).
    """
    for a in alignments:
        if a not in ALIGNMENTS:
            raise ValueError(f"unknown alignment {a!r}; choose from {ALIGNMENTS}")
    record = {"name": seq.name, "frames": seq.num_frames, "frames_in_file": seq.frames_in_file,
              "tracks": seq.num_tracks, "queries": int(seq.query.sum()), "skipped": None}
    try:
        gt, pred, dropped = protocol_tracks(seq, arrays)
    except NoQueries as why:
        record["skipped"] = str(why)
        record["metrics"] = {a: {k: float("nan") for k in METRIC_KEYS} for a in alignments}
        return record
    record["scored_queries"] = int(gt.shape[1])
    record["dropped_out_of_bounds"] = dropped
    record["metrics"] = {}
    for a in alignments:
        m = worldtrack(gt, pred, alignment=a, num_frames=None, dynamic_threshold=dynamic_threshold,
                       dynamic_alignment=a, seed=seed)
        record["metrics"][a] = {k: float(m[k]) for k in METRIC_KEYS}
        record["num_dynamic"] = int(m["num_dynamic"])
    return record


def aggregate(records: Sequence[Mapping], subsets: Sequence[str], alignments: Sequence[str],
              dynamic_epe_divisor: str = "all_valid") -> dict:
    """``metrics[alignment][subset][metric]`` (+ ``average``: the plain mean of the subsets).

    Per subset as St4RTrack's ``eval_tapvid3d`` (one call per data type): NaN-skipping means,
    Dynamic EPE divided by the number of sequences with a valid all-points EPE
    (``dynamic_epe_divisor="all_valid"``) or by those with dynamic tracks (``"dynamic"``).
    ``average`` is ours (St4RTrack and the paper give none): only over subsets with a number.
    """
    if dynamic_epe_divisor not in ("all_valid", "dynamic"):
        raise ValueError("dynamic_epe_divisor must be 'all_valid' (St4RTrack) or 'dynamic'")
    out = {}
    for a in alignments:
        out[a] = {}
        for sub in subsets:
            rows = [r["metrics"][a] for r in records if r["subset"] == sub]
            if not rows:
                continue
            agg = aggregate_worldtrack(rows, st4rtrack_dynamic_epe=dynamic_epe_divisor == "all_valid")
            n_valid = sum(1 for r in rows if not np.isnan(r["epe"]))
            out[a][sub] = {k: agg[k] for k in METRIC_KEYS} | {"sequences_averaged": n_valid}
        present = [s for s in subsets if s in out[a]]
        if present:
            out[a]["average"] = {k: float(np.nanmean([out[a][s][k] for s in present]))
                                 if any(not np.isnan(out[a][s][k]) for s in present) else float("nan")
                                 for k in METRIC_KEYS}
    return out


def alignment_label(alignment: str, num_frames: int, dynamic_threshold: float) -> str:
    return (f"{ALIGNMENT_LABELS[alignment]}, first {num_frames} frames; Dynamic: the same refit on "
            f"tracks whose GT path exceeds {dynamic_threshold} m")
