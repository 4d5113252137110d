"""Behaviour preserved (issues 19, 27): the shards and the training clips of small scenes.

Every case converts small scenes in-process (`build_source(cfg).convert(ref)`, what a conversion
task runs, without Ray) into the members the shard writer receives (`encode_sample`); the clip
cases cut clips from those samples with `train.clips.make_clip` / `make_clip_from_raw` and a
seeded generator. What is kept of each (behaviour_recorded.jsonl, a line per sample or clip):
sample keys, member names and meta.json's non-float values exactly; of every decoded array its
shape and dtype exactly and a summary (`summarise_array`: sampled pixels of an image, five
numbers of any other array) within the tolerances stated below with what they were measured
against (`PIXEL_MEAN_ABS`, `FLOAT_RTOL`, ...).

Why not SHA-256 of the bytes any more (issue 27): the first version of this file hashed every
member and clip array, and a machine other than the recording one got other hashes (an AVX-512
Xeon: the augmented VKITTI2 clip; a Zen 3: 7 of the 12 shard cases, 2 of the 3 clip cases). No member is
the result of exact arithmetic only: the test scenes are rendered with matrix products, depth is
log-encoded, images are resampled. Measured on a Zen 3 (AVX2) machine, with the shards of one run
held fixed where a clip was concerned, each of these changed bytes while changing values only in
the last bits:
  * OpenBLAS's kernel, chosen by CPU model (OPENBLAS_CORETYPE; NumPy's matmul, inv, svd): the
    test scenes' pixels and poses, so the JPEG bytes, cam2world, instance_se3, meta.json;
  * NumPy's SIMD-dispatched log/exp (NPY_DISABLE_CPU_FEATURES): depth codes, clip depth, scale;
  * OpenCV's uint8 INTER_AREA resize, whose weights are float (cv2.setUseOptimized(False)):
    pixels of the VKITTI2 clips (a 60x160 window shrunk to the crop), by one level.
The issue's machine (AVX-512) differed from the recording one in the augmented VKITTI2 clip
only, also with ATen's, NumPy's and OpenCV's AVX-512 paths off: of the above, only the BLAS
kernel is untouched by those switches (this machine, without AVX-512, cannot run that kernel to
confirm it). Bit for bit, on every machine, holds only what is computed in one process on the
same bytes: the loader's fast path against its reference path (test_training_clips_are_preserved).

The summaries were recorded (issue 27, on an AMD Zen 3 with AVX2) from the code that, on an
AVX-512 machine, still gave the SHA-256 values recorded before the issue-19 consolidation (main at
a80a27e) for every shard and every clip but the augmented VKITTI2 one. To record anew (only for
an intended change of the output, with the reason in the commit):
`PYTHONPATH=$PWD python -m tests.test_behaviour_preserved`.
"""
from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np
import pytest

from common import geometry
from pipeline import shards, synthetic
from pipeline.sample_data import ensure_builtin_sample
from pipeline.sources import build_source

from . import fake_datasets as fd
from .conftest import SIZE, dataset_section, job_config
from .fixtures.movi_f_record import write_movi_f_tfds


def convert_all(cfg: dict) -> dict[str, dict[str, bytes]]:
    """{sample key: encoded members} of every scene of the source, in its scene order."""
    source = build_source(cfg)
    out = {}
    for ref in source.list_scenes():
        for sample in source.convert(ref):
            out[sample.key] = shards.encode_sample(sample, cfg["shard"]["jpeg_quality"])
    return out


# --------------------------------------------------------------------------- the fixtures


def _dataset(root: Path, name: str, **dataset) -> dict:
    """conf/dataset/<name>.yaml with the case's settings on top (conftest.dataset_section)."""
    cfg = job_config(root, root / "out")
    cfg["dataset"] = dataset_section(name, root, dataset)
    return cfg


# The cases were recorded with settings that conf/dataset/*.yaml now sets otherwise (the paper's
# runs): the readers' code defaults before issue 29, given here so that the recorded output holds.
RECORDED_WINDOW = {"min_window_frames": 2}
RECORDED_TRACKS = {"min_track_length": 1}


def case_builtin(tmp: Path) -> dict:
    # The built-in sample as `python -m pipeline.preprocess` writes it (conf/dataset/kubric.yaml's
    # generator settings), fewer scenes and frames to stay fast.
    root = ensure_builtin_sample("kubric", {"dir": str(tmp / "builtin"), "splits": {"train": 1, "validation": 1},
                                            "seed": 0, "num_frames": 8, "height": 128, "width": 128})
    cfg = _dataset(root, "kubric", alignment={})
    cfg["resolution"]["long_side"] = 126
    return cfg


def case_kubric(tmp: Path) -> dict:
    synthetic.write_sample_dataset(tmp / "k" / "train", num_scenes=2, seed=10, num_frames=8, height=SIZE, width=SIZE)
    return _dataset(tmp / "k", "kubric", alignment={})


def case_movi_f(tmp: Path) -> dict:
    # the released validation video 900 (tests/fixtures/movi_f_tfds); recorded when the fixture also
    # held the train videos 500 and 501, its line is the one kept of the three
    cfg = _dataset(write_movi_f_tfds(tmp / "movi_f_tfds"), "movi_f", config="128x128", version=None,
                   alignment={})
    cfg["resolution"]["long_side"] = 126
    return cfg


def case_stereo4d(tmp: Path) -> dict:
    hw = (SIZE, SIZE)
    scene = fd.make_scene(num_frames=8, hw=hw, K=fd.stereo4d_intrinsics(hw), seed=5)
    observed = scene.vis & (np.random.default_rng(1).random(scene.vis.shape) > 0.3)
    fd.write_stereo4d(tmp / "s", "vidA_130030030", scene, split="train", observed=observed)
    return _dataset(tmp / "s", "stereo4d", window={"window_length": 4, **RECORDED_WINDOW},
                    filters={"min_valid_points": 10, **RECORDED_TRACKS})


def case_pointodyssey(tmp: Path) -> dict:
    fd.write_pointodyssey(tmp / "p" / "train" / "ani_1", fd.make_scene(num_frames=8, hw=(90, 160), seed=11))
    return _dataset(tmp / "p", "pointodyssey", window={"window_length": 4, **RECORDED_WINDOW},
                    filters={**RECORDED_TRACKS, "max_tracks": None}, skip_prefixes=[])


def case_dynamic_replica(tmp: Path) -> dict:
    hw = (72, 128)
    fd.write_dynamic_replica(tmp / "d", "train", "a1b2c3-3_obj", fd.make_scene(num_frames=8, hw=hw, seed=21),
                             right=fd.make_scene(num_frames=8, hw=hw, seed=99), fmt="ndc_isotropic")
    fd.write_dynamic_replica(tmp / "d", "valid", "d4e5f6-1_obj", fd.make_scene(num_frames=4, hw=hw, seed=22),
                             fmt="ndc_norm_image_bounds")
    return _dataset(tmp / "d", "dynamic_replica", window={"window_length": 4, **RECORDED_WINDOW},
                    filters={**RECORDED_TRACKS, "max_tracks": None})


def case_mcap(tmp: Path) -> dict:
    (tmp / "m").mkdir(parents=True)
    fd.write_mcap(tmp / "m" / "rec_a.mcap", fd.make_scene(num_frames=8, hw=(84, SIZE), seed=31), extra_images=2,
                  pose_jitter_ns=0)  # poses at the image stamps: the reader interpolates the transform tree (issue 22)
    return _dataset(tmp / "m", "mcap", window={"window_length": 4, "min_window_frames": 2},
                    topics={"depth": "/camera/depth"}, chunk_windows=None)  # one scene per file


def case_vkitti2(tmp: Path) -> dict:
    n, hw = 6, (60, 160)
    cams = {0: fd.make_rigid_scene(n, hw), 1: fd.make_rigid_scene(n, hw, camera_offset=(0.53, 0, 0))}
    fd.write_vkitti2_raw(tmp / "v" / "Scene01" / "clone", cams)  # dense rigid motion (attach_rigid_motion)
    return _dataset(tmp / "v", "vkitti2", layout="raw", window={"window_length": n, "min_window_frames": 2})


def case_scannetpp(tmp: Path) -> dict:
    n, hw = 5, (84, 112)
    fd.write_scannetpp(tmp / "sc" / "0a5c", fd.make_rigid_scene(n, hw, with_object=False, sky=False))
    fd.write_scannetpp(tmp / "sc" / "1b7d", fd.make_rigid_scene(
        n, hw, with_object=False, sky=False, K=np.array([[70.0, 0, 50.2], [0, 72.0, 40.7], [0, 0, 1]])), prefix="frame_")
    return _dataset(tmp / "sc", "scannetpp", window={"window_length": n, "min_window_frames": 2, "frame_stride": 1})


def case_arkitscenes(tmp: Path) -> dict:
    n = 5
    upright = fd.make_rigid_scene(n, (84, 112), with_object=False, sky=False,
                                  K=np.array([[80.0, 0, 54.3], [0, 81.0, 42.1], [0, 0, 1]]))
    fd.write_arkitscenes_raw(tmp / "a", "Training", "41069021", upright, sky="Left")  # rotate_upright
    return _dataset(tmp / "a", "arkitscenes", layout="raw", sky_from="metadata",
                    window={"window_length": n, "min_window_frames": 2, "frame_stride": 1})


def case_hypersim(tmp: Path) -> dict:
    n = 4
    fd.write_hypersim_preprocessed(tmp / "h" / "ai_001_001" / "cam_00",
                                   fd.make_rigid_scene(n, (84, 112), with_object=False, sky=True), ray=True)
    return _dataset(tmp / "h", "hypersim", depth_kind="ray", window={"window_length": n, "min_window_frames": 2})


def case_waymo(tmp: Path) -> dict:
    n = 4
    scene = fd.make_rigid_scene(n, (60, 160), seed=2, world_rotation=fd.LEVEL_CAMERA)
    fd.write_waymo_preprocessed(tmp / "w" / "segment-1", scene, cam=1)
    fd.write_waymo_preprocessed(tmp / "w" / "segment-1", scene, cam=2)
    return _dataset(tmp / "w", "waymo", window={"window_length": n, "min_window_frames": 2})


CASES = {"builtin": case_builtin, "kubric": case_kubric, "movi_f": case_movi_f, "stereo4d": case_stereo4d,
         "pointodyssey": case_pointodyssey, "dynamic_replica": case_dynamic_replica, "mcap": case_mcap,
         "vkitti2": case_vkitti2, "scannetpp": case_scannetpp, "arkitscenes": case_arkitscenes,
         "hypersim": case_hypersim, "waymo": case_waymo}


# --------------------------------------------------------------------------- summaries


PIXEL_SAMPLES = 256  # pixel values kept of each image array, at positions seeded by its size


def summarise_array(array) -> dict:
    """Shape and dtype of an array, and what the comparison needs of its values:
    * uint8 images: the values at PIXEL_SAMPLES fixed positions (their mean absolute change is
      what `compare_arrays` bounds: resampling changes move most pixels by a level or more);
    * anything else, x of n values: mean, RMS, two fixed random projections sum(x * r) / sqrt(n)
      (r ~ N(0,1) seeded by n: they move with a change anywhere) and the mean absolute step along
      the second-last axis."""
    a = np.asarray(array)
    out = {"shape": list(a.shape), "dtype": str(a.dtype)}
    flat = a.ravel()
    if a.dtype == np.uint8 and flat.size:
        at = np.random.default_rng(flat.size).integers(0, flat.size, PIXEL_SAMPLES)
        return {**out, "pixels": flat[at].tolist()}
    x = a.astype(np.float64)
    if not flat.size:
        return {**out, "stats": []}
    flat = x.ravel()
    r = np.random.default_rng(flat.size).standard_normal((2, flat.size))
    step = np.abs(np.diff(x, axis=-2)).mean() if x.ndim >= 2 and x.shape[-2] > 1 else 0.0
    stats = [flat.mean(), np.sqrt((flat * flat).mean()), *(r @ flat / np.sqrt(flat.size)), step]
    return {**out, "stats": [float(f"{v:.12g}") for v in stats]}


def summarise_sample(members: dict[str, bytes]) -> dict:
    """What the behaviour test keeps of a sample: its member names (exact), its meta (exact but
    for floats) and a summary of each decoded array."""
    decoded = shards.decode_sample({"__key__": "?", **members})
    arrays = {k: summarise_array(v) for k, v in decoded.items() if k not in ("__key__", "meta")}
    return {"members": sorted(members), "meta": decoded["meta"], "arrays": arrays}


def shard_summaries(name: str, tmp: Path) -> dict[str, dict]:
    return {key: summarise_sample(m) for key, m in convert_all(CASES[name](tmp)).items()}


def clip_config():
    from train.clips import ClipConfig, ColourJitter

    return ClipConfig(stride_max=2, zoom=(1.0, 1.4), max_tracks=64,
                      jitter=ColourJitter(enabled=True, prob=1.0, brightness=0.2, contrast=0.2, saturation=0.2, hue=0.05))


def clips_of(name: str, tmp: Path) -> dict[str, dict[str, dict]]:
    """{f"{key}/{aug|centre}": {"decoded": clip, "raw": clip}}: both loader paths, augmented and
    centred, cut from the case's samples with the same seeded generator."""
    from train.clips import ClipSpec, make_clip, make_clip_from_raw

    out, cfg = {}, clip_config()
    for key, members in convert_all(CASES[name](tmp)).items():
        raw = {"__key__": key, **members}
        decoded = shards.decode_sample(raw)
        for augment in (True, False):
            spec = ClipSpec(frames=3, height=56, width=70)
            out[f"{key}/{'aug' if augment else 'centre'}"] = {
                "decoded": make_clip(decoded, spec, np.random.default_rng(7), cfg, augment),
                "raw": make_clip_from_raw(raw, spec, np.random.default_rng(7), cfg, augment)}
    return out


def clip_summaries(name: str, tmp: Path) -> dict[str, dict]:
    return {k: {n: summarise_array(v) for n, v in paths["decoded"].items()} for k, paths in clips_of(name, tmp).items()}


CLIP_CASES = ("kubric", "stereo4d", "vkitti2")


# --------------------------------------------------------------------------- recorded values

RECORDED = Path(__file__).with_name("behaviour_recorded.jsonl")

# Tolerances. Measured spread between the vector paths this file is run under (OpenBLAS Haswell /
# Sandybridge / Prescott kernels, NumPy without AVX2, OpenCV scalar, ATen default; the suite reruns
# it on them: test_behaviour_checks_on_other_vector_paths), and what a changed operation moves
# (test_a_planted_change_is_caught), each bound between the two:
# * pixels, mean absolute change of the sampled values: 0.035 levels measured (OpenCV's
#   float-weighted INTER_AREA moves 3 % of a VKITTI2 clip's pixels by one level); INTER_LINEAR
#   in place of INTER_AREA / INTER_CUBIC moves 0.4 to 1.5 levels.
PIXEL_MEAN_ABS = 0.25
# * the scenes pipeline.synthetic renders (the built-in sample and the kubric case): their
#   shading goes through float32 matrix products, and another BLAS kernel moves 20 to 40 % of
#   their pixels, 1.6 levels on average (OPENBLAS_CORETYPE=Prescott against Haswell), as much
#   as a changed interpolation does; their pixels are held only to a bound that a swapped
#   channel order, another crop or other frames exceed. The other cases' scenes come out of
#   tests/fake_datasets.py and the MOVi-F fixture the same on every kernel measured.
RENDERED_CASES = {"builtin", "kubric"}
RENDERED_PIXEL_MEAN_ABS = 5.0
# * other arrays, each summary number as a fraction of the array's RMS: floats 6.2e-8 measured on
#   mean, RMS and step, 1.1e-6 on the projections (a depth code that rounds the other way after
#   NumPy's log moves a projection by its whole weight); a relative change of 1e-5 of the scale
#   moves 1e-5. Integer and bool arrays (instance ids, track flags, counts): 0 measured; the bound
#   allows a few pixels or tracks at a border.
FLOAT_RTOL, FLOAT_PROJECTION_RTOL = 1e-6, 1e-5
INTEGER_RTOL = 2e-3
# meta.json floats: absolute 1e-5 + relative 1e-6. The absolute part is for angles near 0 that come
# out of arccos (camera_rotation_disagreement_deg: 2.4e-6 deg moved by 5.4e-7 between kernels).
META_ATOL, META_RTOL = 1e-5, 1e-6


def _stats_bounds(dtype: str, rms: float) -> list[float]:
    scale = max(rms, 1e-12)
    if np.dtype(dtype).kind in "fc":
        return [FLOAT_RTOL * scale] * 2 + [FLOAT_PROJECTION_RTOL * scale] * 2 + [FLOAT_RTOL * scale]
    return [INTEGER_RTOL * scale] * 5


def compare_arrays(recorded: dict, now: dict, where: str, pixel_mean_abs: float = PIXEL_MEAN_ABS) -> list[str]:
    """Mismatches of array summaries: shape and dtype exact, values within the tolerances."""
    problems = []
    for name in sorted(set(recorded) | set(now)):
        if name not in recorded or name not in now:
            problems.append(f"{where}: array {name} only {'now' if name in now else 'recorded'}")
            continue
        r, n = recorded[name], now[name]
        if (r["shape"], r["dtype"]) != (n["shape"], n["dtype"]):
            problems.append(f"{where}/{name}: {n['dtype']}{n['shape']}, recorded {r['dtype']}{r['shape']}")
        elif "pixels" in r:
            change = float(np.abs(np.subtract(r["pixels"], n["pixels"], dtype=np.float64)).mean())
            if change > pixel_mean_abs:
                problems.append(f"{where}/{name}: pixels moved {change:.3f} levels on average > {pixel_mean_abs}")
        else:
            for i, (a, b, bound) in enumerate(zip(r["stats"], n["stats"], _stats_bounds(r["dtype"], r["stats"][1]))):
                if abs(a - b) > bound:
                    problems.append(f"{where}/{name}: summary[{i}] {b!r}, recorded {a!r} (bound {bound:.3g})")
    return problems


def compare_meta(recorded, now, where: str) -> list[str]:
    """Mismatches of meta.json: keys, strings, integers and booleans exact; floats within the
    meta tolerance."""
    if isinstance(recorded, dict) and isinstance(now, dict):
        if set(recorded) != set(now):
            return [f"{where}: keys {sorted(now)}, recorded {sorted(recorded)}"]
        return [p for k in sorted(recorded) for p in compare_meta(recorded[k], now[k], f"{where}.{k}")]
    if isinstance(recorded, list) and isinstance(now, list):
        if len(recorded) != len(now):
            return [f"{where}: {len(now)} items, recorded {len(recorded)}"]
        return [p for i, (a, b) in enumerate(zip(recorded, now)) for p in compare_meta(a, b, f"{where}[{i}]")]
    if isinstance(recorded, float) and isinstance(now, (int, float)) and not isinstance(now, bool):
        ok = abs(recorded - now) <= META_ATOL + META_RTOL * abs(recorded)
        return [] if ok else [f"{where}: {now!r}, recorded {recorded!r}"]
    return [] if type(recorded) is type(now) and recorded == now else [f"{where}: {now!r}, recorded {recorded!r}"]


def compare_shards(recorded: dict, now: dict, pixel_mean_abs: float) -> list[str]:
    if sorted(recorded) != sorted(now):
        return [f"sample keys {sorted(now)}, recorded {sorted(recorded)}"]
    problems = []
    for key in sorted(recorded):
        r, n = recorded[key], now[key]
        if r["members"] != n["members"]:
            problems.append(f"{key}: members {n['members']}, recorded {r['members']}")
        problems += compare_meta(r["meta"], n["meta"], f"{key}/meta")
        problems += compare_arrays(r["arrays"], n["arrays"], key, pixel_mean_abs)
    return problems


def compare_clips(recorded: dict, now: dict, pixel_mean_abs: float) -> list[str]:
    if sorted(recorded) != sorted(now):
        return [f"clips {sorted(now)}, recorded {sorted(recorded)}"]
    return [p for key in sorted(recorded) for p in compare_arrays(recorded[key], now[key], key, pixel_mean_abs)]


def pixel_bound(case: str) -> float:
    return RENDERED_PIXEL_MEAN_ABS if case in RENDERED_CASES else PIXEL_MEAN_ABS


def recorded() -> dict:
    """{"shards" | "clips": {case: {key: summary}}} from the file's lines (one sample or clip each)."""
    out: dict = {"shards": {}, "clips": {}}
    for line in RECORDED.read_text().splitlines():
        row = json.loads(line)
        out[row["kind"]].setdefault(row["case"], {})[row["key"]] = row["summary"]
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_shard_members_are_preserved(name, tmp_path):
    assert compare_shards(recorded()["shards"][name], shard_summaries(name, tmp_path), pixel_bound(name)) == []


@pytest.mark.parametrize("name", CLIP_CASES)
def test_training_clips_are_preserved(name, tmp_path):
    clips = clips_of(name, tmp_path)
    # Exact on every machine: the loader's fast path cuts the same clip as the reference path, bit
    # for bit (the same operations on the same bytes in one process).
    for key, paths in clips.items():
        assert sorted(paths["raw"]) == sorted(paths["decoded"]), key
        for array in paths["decoded"]:
            a, b = np.asarray(paths["decoded"][array]), np.asarray(paths["raw"][array])
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), f"{key}/{array}"
    now = {k: {n: summarise_array(v) for n, v in paths["decoded"].items()} for k, paths in clips.items()}
    assert compare_clips(recorded()["clips"][name], now, pixel_bound(name)) == []


def _linear_resize(frame, dst_hw):
    import cv2

    return cv2.resize(frame, (dst_hw[1], dst_hw[0]), interpolation=cv2.INTER_LINEAR)


def _scaled_normalisation(original):
    return lambda *args: original(*args) * (1 + 1e-5)


def _swapped_channels(original):
    return lambda data, what="rgb": original(data, what)[..., ::-1]


# (case, what is compared, module attribute replaced, its replacement, the array that must differ)
PLANTED = {
    "clip resize INTER_LINEAR": ("vkitti2", "clips", (geometry, "resize_rgb"), lambda _: _linear_resize, "images"),
    "clip scale 1 + 1e-5": ("vkitti2", "clips", (geometry, "normalise_depth_scene"), _scaled_normalisation, "depth"),
    "BGR on a rendered scene": ("kubric", "clips", (shards, "decode_rgb"), _swapped_channels, "images"),
    "shard resize INTER_LINEAR": ("waymo", "shards", (geometry, "resize_rgb"), lambda _: _linear_resize, "rgb"),
}


@pytest.mark.parametrize("plant", sorted(PLANTED))
def test_a_planted_change_is_caught(plant, tmp_path, monkeypatch):
    """The tolerances leave room for other kernels, not for another operation."""
    case, kind, (module, attr), replacement, array = PLANTED[plant]
    monkeypatch.setattr(module, attr, replacement(getattr(module, attr)))
    if kind == "clips":
        problems = compare_clips(recorded()["clips"][case], clip_summaries(case, tmp_path), pixel_bound(case))
    else:
        problems = compare_shards(recorded()["shards"][case], shard_summaries(case, tmp_path), pixel_bound(case))
    missed = [key for key in recorded()[kind][case] if not any(p.startswith(f"{key}/{array}") for p in problems)]
    assert not missed, (missed, problems)


# The vector paths the check is rerun on, each in a fresh interpreter (a library picks its
# kernels when it is loaded): the ones measured to change bytes (see the module docstring) and
# ATen's, which the trainer's tensors go through (these paths are NumPy and OpenCV only; the
# switch makes sure of it). Two interpreters, not one per switch, to keep the rerun short.
VECTOR_PATHS = {
    "ATen default, NumPy baseline SIMD, OpenCV scalar":
        ({"ATEN_CPU_CAPABILITY": "default", "NPY_DISABLE_CPU_FEATURES": "X86_V3"}, True),
    "ATen avx2, OpenBLAS Sandybridge kernels":
        ({"ATEN_CPU_CAPABILITY": "avx2", "OPENBLAS_CORETYPE": "Sandybridge"}, False),
}


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="the kernels named are x86-64's")
@pytest.mark.parametrize("path", sorted(VECTOR_PATHS))
def test_behaviour_checks_on_other_vector_paths(path):
    """The recorded values hold on other kernels than this machine's defaults."""
    import os
    import subprocess
    import sys

    env_vars, opencv_scalar = VECTOR_PATHS[path]
    root = Path(__file__).resolve().parents[1]
    setup = "import cv2; cv2.setUseOptimized(False); " if opencv_scalar else ""
    code = setup + "import sys, pytest; sys.exit(pytest.main(['-q', '-p', 'no:cacheprovider', *sys.argv[1:]]))"
    tests = [f"{__file__}::{test.__name__}"
             for test in (test_shard_members_are_preserved, test_training_clips_are_preserved)]
    env = {**os.environ, **env_vars, "PYTHONPATH": str(root)}
    done = subprocess.run([sys.executable, "-c", code, *tests], cwd=root, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "15 passed" in done.stdout, done.stdout[-3000:]


def _record(tmp: Path) -> dict:
    return {"shards": {n: shard_summaries(n, tmp / n) for n in sorted(CASES)},
            "clips": {n: clip_summaries(n, tmp / f"clip_{n}") for n in CLIP_CASES}}


if __name__ == "__main__":  # record anew (see the module docstring)
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rows = [json.dumps({"kind": kind, "case": case, "key": key, "summary": summary}, sort_keys=True)
                for kind, cases in _record(Path(tmp)).items() for case, samples in cases.items()
                for key, summary in samples.items()]
    RECORDED.write_text("\n".join(rows) + "\n")
    print(f"wrote {RECORDED}")
