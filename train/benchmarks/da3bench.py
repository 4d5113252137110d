"""DA3Bench camera pose (paper Table 2, "Pose" columns: AUC@3 / AUC@30) with Depth Anything 3's
benchmark protocol (``reference/metrics.md`` §4.1; ``DA3:src/depth_anything_3/bench``).

* Ground truth: :mod:`.da3bench_data` (the release as ``hf download depth-anything/DA3-BENCH``
  unpacks it; DA3's scene lists, frame order and filters), at most ``max_frames`` (100) frames per
  scene, DA3's seed-42 sample, taken BEFORE inference as DA3's evaluator does.
* Predictions: ``<predictions>/<subset>/<scene>.npz`` with the sampled frames' cameras, either
  ``cam2world`` (n, 4, 4) (ours) or ``extrinsics`` (n, 3|4, 4) world-to-camera (DA3's own
  ``exports/mini_npz/results.npz`` key), in the sampled frames' order.
* Scoring: :func:`train.metrics.pose_auc` with ``composition`` (``da3`` default: re-base on camera
  0, pairs E_i^-1 E_j; ``vggt`` selectable, labelled); per scene, then the plain mean over the
  scenes of a subset (``_mean_of_dicts``), ``average`` = mean over the subsets (DA3's summary).
* Table 2's DTU pose column is DA3's ``dtu64`` (pose-only DTU, 64 views; ``pose_only`` preset).

Not here (reported as not done): unposed reconstruction (Chamfer / F-score, TSDF fusion).
For ``scannetpp`` DA3 undistorts and crops the iPhone frames before inference; the predict half
here feeds the stored frames unchanged (the score half is unaffected).
"""

from __future__ import annotations

from struct import error as struct_error  # a truncated COLMAP .bin

import cv2
import numpy as np

from pipeline.geometry import invert_se3
from train.metrics.pose import COMPOSITIONS, pose_auc

from . import da3bench_data as d3
from .core import BadInput, Benchmark, Video, check_array, fmt

METRICS = ("auc_3", "auc_30")


class DA3BenchPose(Benchmark):
    def __init__(self, cfg):
        super().__init__(cfg)
        if cfg["composition"] not in COMPOSITIONS:
            raise SystemExit(f"da3bench: composition must be one of {COMPOSITIONS}, got {cfg['composition']!r}")
        for s in cfg["subsets"]:
            if s not in d3.SUBSETS:
                raise SystemExit(f"da3bench: unknown subset {s!r}; choose from {d3.SUBSETS}")

    def videos(self) -> list[Video]:
        out = []
        for subset in self.cfg["subsets"]:
            try:
                names = d3.scenes(self.root, subset)
            except FileNotFoundError as exc:  # HiRoom's list is part of the release
                raise SystemExit(f"da3bench: {exc}") from None
            out += [Video(subset, d3.scene_name(subset, s), s) for s in names]
        return out

    def _gt(self, video: Video):
        try:
            return d3.sampled_cameras(self.root, video.subset, video.source, int(self.cfg["max_frames"]))
        except (FileNotFoundError, ValueError, OSError, struct_error) as exc:
            raise BadInput(f"ground truth: {type(exc).__name__}: {exc}") from None

    def protocol(self) -> dict:
        c = self.cfg
        return {"subsets": list(c["subsets"]), "composition": c["composition"],
                "max_frames": int(c["max_frames"]), "sampling": "random.seed(42); shuffle; first max_frames, sorted "
                "(DA3 evaluator._sample_frames), before inference",
                "pairs": "all i < j; error = max(rotation geodesic, sign-invariant translation angle)",
                "auc": "1-degree histogram to T, mean of the cumulative sum (calculate_auc_np)",
                "aggregation": "per scene, mean over scenes; average = mean over subsets",
                "reference": "ByteDance-Seed/Depth-Anything-3 @ 2c21ea8 bench/utils.py compute_pose, bench/evaluator.py",
                "predict_long_side": int(self.cfg.get("long_side", 518))}

    def predict(self, model, video: Video) -> dict:
        files, _ = self._gt(video)
        frames = []
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise BadInput(f"unreadable image {f}")
            frames.append(img[:, :, ::-1])
        out = model.forward(model.resize(frames), keys=("cam2world",))
        return {"cam2world": out["cam2world"].astype(np.float32)}

    def _pred_cam2world(self, arrays) -> np.ndarray:
        if "cam2world" in arrays:
            return check_array(arrays, "cam2world", (None, 4, 4), "f").astype(np.float64)
        if "extrinsics" in arrays:  # DA3's results.npz: w2c, 3x4 or 4x4
            e = arrays["extrinsics"]
            check_array(arrays, "extrinsics", (None, e.shape[1] if e.ndim == 3 else 4, 4), "f")
            if e.shape[1] not in (3, 4):
                raise BadInput(f"extrinsics has shape {e.shape}, expected (n, 3|4, 4)")
            h = np.tile(np.eye(4), (e.shape[0], 1, 1))
            h[:, : e.shape[1]] = e
            return invert_se3(h)
        raise BadInput(f"prediction has neither 'cam2world' nor 'extrinsics' (has {sorted(arrays)})")

    def check_prediction(self, video: Video, arrays) -> None:
        c2w = self._pred_cam2world(arrays)
        _, ext = self._gt(video)
        if c2w.shape[0] != ext.shape[0]:
            raise BadInput(f"{c2w.shape[0]} predicted cameras; DA3's sample of this scene has {ext.shape[0]} frames")

    def score(self, video: Video, arrays) -> dict:
        _, ext = self._gt(video)
        m = pose_auc(self._pred_cam2world(arrays), invert_se3(ext), thresholds=(3, 30),
                     composition=str(self.cfg["composition"]), max_frames=-1)  # sampled before inference
        return {"frames": int(ext.shape[0]), "auc_3": m["auc@3"], "auc_30": m["auc@30"], "num_pairs": m["num_pairs"]}

    def aggregate(self, records: list[dict]) -> dict:
        per = {}
        for subset in self.cfg["subsets"]:
            rs = [r for r in records if r["subset"] == subset]
            if rs:
                per[subset] = {k: float(np.mean([r[k] for r in rs])) for k in METRICS} | {"scenes": len(rs)}
        if per:
            per["average"] = {k: float(np.mean([v[k] for v in per.values()])) for k in METRICS}
        return {str(self.cfg["composition"]): per}

    def table(self, results: dict) -> str:
        paper = results.get("paper") or {}
        order = [s for s in ("hiroom", "eth3d", "dtu64", "7scenes", "scannetpp") if s in self.cfg["subsets"]]
        counts = results["videos"]["per_subset"]
        lines = []
        for comp, per in results["metrics"].items():
            lines += [f"## {paper.get('table', 'DA3Bench pose')}: AUC@3 / AUC@30 (x100), composition={comp}", "",
                      "| Model | " + " | ".join(order) + " | average |", "|---|" + "---|" * (len(order) + 1)]
            cells = ["ours (this run)"] + [f"{fmt(per.get(s, {}).get('auc_3'), digits=2)} / "
                                           f"{fmt(per.get(s, {}).get('auc_30'), digits=2)}" for s in order + ["average"]]
            lines.append("| " + " | ".join(cells) + " |")
            if comp == paper.get("composition"):
                for name, vals in (paper.get("rows") or {}).items():
                    cells = [f"{name} (paper)"] + [
                        f"{vals[s]['auc_3']:.2f} / {vals[s]['auc_30']:.2f}" if s in vals else "—" for s in order] + ["—"]
                    lines.append("| " + " | ".join(cells) + " |")
            lines += ["", "Scenes scored: " + ", ".join(f"{s} {counts[s]['scored']}/{counts[s]['expected']}"
                                                      for s in order if s in counts), ""]
        if paper.get("note"):
            lines += [str(paper["note"]), ""]
        return "\n".join(lines)

