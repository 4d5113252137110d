"""Behaviour preserved (issue 19): the shards and the training clips, byte for byte.

The SHA-256 values below were recorded on the code *before* the issue-19 consolidation (main at
a80a27e). Every case converts small scenes in-process (`build_source(cfg).convert(ref)`, what a
conversion task runs, without Ray) and hashes each sample's tar members exactly as the shard
writer receives them (`encode_sample`): names and bytes, in name order. The tar container adds
only headers with a fixed mtime, so equal members give equal shards. The clip cases hash what
`train.clips.make_clip` / `make_clip_from_raw` cut from such samples with a seeded generator.

A refactor that changes any float operation order shows up here as a different hash. To record
anew (only for an intended change of the output, with the reason in the commit):
`PYTHONPATH=$PWD python -m tests.test_behaviour_preserved`.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from pipeline import shards, synthetic
from pipeline.sample_data import ensure_builtin_sample
from pipeline.sources import build_source

from . import fake_datasets as fd
from .conftest import SHARED_REFERENCE, SIZE, job_config


def _members_digest(members: dict[str, bytes]) -> str:
    h = hashlib.sha256()
    for name in sorted(members):
        data = members[name] if isinstance(members[name], bytes) else str(members[name]).encode()
        h.update(name.encode() + b"\0" + len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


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
    cfg = job_config(root, root / "out")
    cfg["dataset"] = {"name": name, "root": str(root), **dataset}
    return cfg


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
    cfg = _dataset(SHARED_REFERENCE / "fixtures" / "movi_f_tfds", "movi_f", config="128x128", version=None,
                   alignment={})
    cfg["resolution"]["long_side"] = 126
    return cfg


def case_stereo4d(tmp: Path) -> dict:
    hw = (SIZE, SIZE)
    scene = fd.make_scene(num_frames=8, hw=hw, K=fd.stereo4d_intrinsics(hw), seed=5)
    observed = scene.vis & (np.random.default_rng(1).random(scene.vis.shape) > 0.3)
    fd.write_stereo4d(tmp / "s", "vidA_130030030", scene, split="train", observed=observed)
    return _dataset(tmp / "s", "stereo4d", window={"window_length": 4}, filters={"min_valid_points": 10})


def case_pointodyssey(tmp: Path) -> dict:
    fd.write_pointodyssey(tmp / "p" / "train" / "ani_1", fd.make_scene(num_frames=8, hw=(90, 160), seed=11))
    return _dataset(tmp / "p", "pointodyssey", window={"window_length": 4})


def case_dynamic_replica(tmp: Path) -> dict:
    hw = (72, 128)
    fd.write_dynamic_replica(tmp / "d", "train", "a1b2c3-3_obj", fd.make_scene(num_frames=8, hw=hw, seed=21),
                             right=fd.make_scene(num_frames=8, hw=hw, seed=99), fmt="ndc_isotropic")
    fd.write_dynamic_replica(tmp / "d", "valid", "d4e5f6-1_obj", fd.make_scene(num_frames=4, hw=hw, seed=22),
                             fmt="ndc_norm_image_bounds")
    return _dataset(tmp / "d", "dynamic_replica", window={"window_length": 4})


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
    return _dataset(tmp / "sc", "scannetpp", window={"window_length": n, "min_window_frames": 2})


def case_arkitscenes(tmp: Path) -> dict:
    n = 5
    upright = fd.make_rigid_scene(n, (84, 112), with_object=False, sky=False,
                                  K=np.array([[80.0, 0, 54.3], [0, 81.0, 42.1], [0, 0, 1]]))
    fd.write_arkitscenes_raw(tmp / "a", "Training", "41069021", upright, sky="Left")  # rotate_upright
    return _dataset(tmp / "a", "arkitscenes", layout="raw", sky_from="metadata",
                    window={"window_length": n, "min_window_frames": 2})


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


def shard_digests(name: str, tmp: Path) -> dict[str, str]:
    return {key: _members_digest(m) for key, m in convert_all(CASES[name](tmp)).items()}


# --------------------------------------------------------------------------- training clips


def clip_config():
    from train.clips import ClipConfig, ColourJitter

    return ClipConfig(stride_max=2, zoom=(1.0, 1.4), max_tracks=64,
                      jitter=ColourJitter(enabled=True, prob=1.0, brightness=0.2, contrast=0.2, saturation=0.2, hue=0.05))


def clip_digests(name: str, tmp: Path) -> dict[str, str]:
    """Clips (both loader paths, augmented and centred) cut from the case's samples."""
    from train.clips import ClipSpec, make_clip, make_clip_from_raw

    out, cfg = {}, clip_config()
    for key, members in convert_all(CASES[name](tmp)).items():
        raw = {"__key__": key, **members}
        decoded = shards.decode_sample(raw)
        for augment in (True, False):
            spec = ClipSpec(frames=3, height=56, width=70)
            for path, make in (("decoded", lambda rng: make_clip(decoded, spec, rng, cfg, augment)),
                               ("raw", lambda rng: make_clip_from_raw(raw, spec, rng, cfg, augment))):
                clip = make(np.random.default_rng(7))
                blob = {k: (np.ascontiguousarray(v).tobytes() + str(np.asarray(v).dtype).encode()
                            + str(np.shape(v)).encode()) for k, v in clip.items()}
                out[f"{key}/{'aug' if augment else 'centre'}/{path}"] = _members_digest(blob)
    return out


CLIP_CASES = ("kubric", "stereo4d", "vkitti2")


# --------------------------------------------------------------------------- recorded values


EXPECTED_SHARDS: dict[str, dict[str, str]] = {'arkitscenes': {'arkitscenes_train_41069021_000': '964fd8e181cdc6eb4a5a6310f25dab014c9712f3786ca99cad45f9e0b3a18ea8'},
 'builtin': {'kubric_train_00000_000': '57bb9f20aff81f0886bb3741052d02cf049dce745e59e74d34290d7136bfb733',
             'kubric_validation_01000_000': '52dc88f5b4f56b9896f6f7167486a8a2432a9edc22ad304f0a803dc41220e7d7'},
 'dynamic_replica': {'dynamic_replica_train_a1b2c3-3_obj_000': '8ef132242d63fa4085d448d57f5f216b6f13a56d3293e9abc697f275566fbee8',
                     'dynamic_replica_train_a1b2c3-3_obj_004': 'b0af023d8b55b955fd15aeca1e58d0cb3c73c631a05eb36164917af1a0b24cf1',
                     'dynamic_replica_valid_d4e5f6-1_obj_000': 'c55395f4f46f9eca22051eb91b39869afdea33bb382dd2c68fd5f2e90c1635eb'},
 'hypersim': {'hypersim_train_ai_001_001_cam_00_000': 'bc0dfa77c28e0a892cf6fe294cdca975149de4ffa8285f6615fee42640bfff62'},
 'kubric': {'kubric_train_00010_000': '0ecaa50723f406df8942e7ea4310aaab155cdfafd37274551d6f1273ea6d7ec1',
            'kubric_train_00011_000': 'acbbadee100f54496c16e2891c07b53b7d34d5c1b7a86a96b1bbb3458465eaba'},
 # mcap re-recorded after issue 22 (transform-tree interpolation: cam2world within 7e-17, meta gains the
 # calibration, topics and drop counts); every other value is the one recorded before issue 19.
 'mcap': {'mcap_train_rec_a_000': '0fabcd13d4ea6b3500352d4e584b1bb52c8a9bdb91084d7e7a55f6085633ffa8',
          'mcap_train_rec_a_004': '77715a4558e8fb3ee459e03bbe551b21ba46b36763c28afc1f1aecc1ed3aa8a8'},
 'movi_f': {'movi_f_train_00000_00000_000': '3a54fcc2f7cd42c7e23a20fb1ccc54dd9f9c419d1a78fbfdbbe02a2ad2d8a766',
            'movi_f_train_00000_00001_000': '438901442136bff52bb5a7803b8343992d7daa4f14bead7cdf12a0efe313c0fd',
            'movi_f_validation_00000_00000_000': '27abb92b4388fac115d48fb9ee6406a046f243b538460d7148624fed8e357185'},
 'pointodyssey': {'pointodyssey_train_ani_1_000': 'fcd00b65fcdb41414c45e7e9cc941ea2161a4a41563278218edfbb98fe062e99',
                  'pointodyssey_train_ani_1_004': '5814c30633cccf1df572965d8877c4a5e57050d2e01f27da088c94db7aaceb37'},
 'scannetpp': {'scannetpp_train_0a5c_dslr_000': '2718d7ef3ee1122170e130f2259e0866a8a85001e39c06f92c685b393332e558',
               'scannetpp_train_1b7d_iphone_000': '582320102a65228e622fae9a72cc38264a09651617aaaaa60fcba0871de52afd'},
 'stereo4d': {'stereo4d_train_vidA_130030030_000': '9d235ce2344eb014c3df24dab3c2a1a18457ea0c89a8db88849c4ed849348f35',
              'stereo4d_train_vidA_130030030_004': 'd6daa886ca33bd62a65230e710f8986d0d5d4ecf35b17e02b487f32271c83514'},
 'vkitti2': {'vkitti2_train_Scene01_clone_Camera_0_000': 'dc6d7e720fe6e0906d52328fafbd90efea0525403a708d6599102dbde93ac0d8',
             'vkitti2_train_Scene01_clone_Camera_1_000': '0eccac21d64b18d1cdf24a4de2716294e890ec0ab11a0230a82bfb4af00de50f'},
 'waymo': {'waymo_train_segment-1_cam1_000': 'c228f6d9fc2f2da094b225a7566a7f17ffb8c594ba6028467152223f55e55f2d',
           'waymo_train_segment-1_cam2_000': 'e79fa0b658f9d9d62b944059b2932e74ebb5b14b31be9d4a6bccb3a232a30132'}}
EXPECTED_CLIPS: dict[str, dict[str, str]] = {'kubric': {'kubric_train_00010_000/aug/decoded': 'ee17fe4f1e52edc5eea2ee24b7f5d799dafc34690ce096b8979e51b235023d79',
            'kubric_train_00010_000/aug/raw': 'ee17fe4f1e52edc5eea2ee24b7f5d799dafc34690ce096b8979e51b235023d79',
            'kubric_train_00010_000/centre/decoded': 'b6d57ba83c84c120fbe96c9c40a2236cc82d855511748ab409c8fb70db91400c',
            'kubric_train_00010_000/centre/raw': 'b6d57ba83c84c120fbe96c9c40a2236cc82d855511748ab409c8fb70db91400c',
            'kubric_train_00011_000/aug/decoded': '3776c11c7b9f76f415deb900120f5218d9835050c09b6291573db3547243c2c8',
            'kubric_train_00011_000/aug/raw': '3776c11c7b9f76f415deb900120f5218d9835050c09b6291573db3547243c2c8',
            'kubric_train_00011_000/centre/decoded': 'd27ba4a52b423ba48bbeb0ec5f9958c8048fca282a43fbc96742015f1f5ee29b',
            'kubric_train_00011_000/centre/raw': 'd27ba4a52b423ba48bbeb0ec5f9958c8048fca282a43fbc96742015f1f5ee29b'},
 'stereo4d': {'stereo4d_train_vidA_130030030_000/aug/decoded': '3307e9ae53c9f58b570413985adbc236308530fe3d1028569c2588140ada064a',
              'stereo4d_train_vidA_130030030_000/aug/raw': '3307e9ae53c9f58b570413985adbc236308530fe3d1028569c2588140ada064a',
              'stereo4d_train_vidA_130030030_000/centre/decoded': '71e6d13dfdfa0db7488c395b3d14dd1a8c9113ff7b48a03c0236382b54c62317',
              'stereo4d_train_vidA_130030030_000/centre/raw': '71e6d13dfdfa0db7488c395b3d14dd1a8c9113ff7b48a03c0236382b54c62317',
              'stereo4d_train_vidA_130030030_004/aug/decoded': '504ac911bfc8e05b39f24fa12c4e13d58b64980379debec6209cb3f030899fee',
              'stereo4d_train_vidA_130030030_004/aug/raw': '504ac911bfc8e05b39f24fa12c4e13d58b64980379debec6209cb3f030899fee',
              'stereo4d_train_vidA_130030030_004/centre/decoded': '66a136488bcba17fb0f37e70da8ebd2b0aa509ac9739bc09d6c2c515c1d60dbe',
              'stereo4d_train_vidA_130030030_004/centre/raw': '66a136488bcba17fb0f37e70da8ebd2b0aa509ac9739bc09d6c2c515c1d60dbe'},
 'vkitti2': {'vkitti2_train_Scene01_clone_Camera_0_000/aug/decoded': 'dbc47f7f76129335869a87d4ac6415afc4a0405af17d661eb5dc0ed493b74aff',
             'vkitti2_train_Scene01_clone_Camera_0_000/aug/raw': 'dbc47f7f76129335869a87d4ac6415afc4a0405af17d661eb5dc0ed493b74aff',
             'vkitti2_train_Scene01_clone_Camera_0_000/centre/decoded': '1fa4debe7f372ae473752b41c083e1fdd960af6c436ebf3006f26ba17ec7bb8a',
             'vkitti2_train_Scene01_clone_Camera_0_000/centre/raw': '1fa4debe7f372ae473752b41c083e1fdd960af6c436ebf3006f26ba17ec7bb8a',
             'vkitti2_train_Scene01_clone_Camera_1_000/aug/decoded': '3703ac8ab33cbe84706ef3fe1e1af708a31c155f278f88ac8ee211e4b993feaf',
             'vkitti2_train_Scene01_clone_Camera_1_000/aug/raw': '3703ac8ab33cbe84706ef3fe1e1af708a31c155f278f88ac8ee211e4b993feaf',
             'vkitti2_train_Scene01_clone_Camera_1_000/centre/decoded': '22d8365571ea3f9a7413aa1f9c8a3b2057728d723182f49273fe62929dfad81c',
             'vkitti2_train_Scene01_clone_Camera_1_000/centre/raw': '22d8365571ea3f9a7413aa1f9c8a3b2057728d723182f49273fe62929dfad81c'}}


@pytest.mark.parametrize("name", sorted(CASES))
def test_shard_members_are_byte_identical(name, tmp_path):
    assert shard_digests(name, tmp_path) == EXPECTED_SHARDS[name]


@pytest.mark.parametrize("name", CLIP_CASES)
def test_training_clips_are_byte_identical(name, tmp_path):
    assert clip_digests(name, tmp_path) == EXPECTED_CLIPS[name]


if __name__ == "__main__":  # print the values to record (see the module docstring)
    import pprint
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        shards_now = {n: shard_digests(n, Path(tmp) / n) for n in sorted(CASES)}
        clips_now = {n: clip_digests(n, Path(tmp) / f"clip_{n}") for n in CLIP_CASES}
    print("EXPECTED_SHARDS: dict[str, dict[str, str]] = " + pprint.pformat(shards_now, width=120))
    print("EXPECTED_CLIPS: dict[str, dict[str, str]] = " + pprint.pformat(clips_now, width=120))
