"""COLMAP and glTF exports (model.export_scene) of a generated scene with known geometry: pycolmap
reads the model back with multi-frame observations at the analytic pixels, its bundle adjustment
runs and the reprojection error does not grow; trimesh reads the GLB back with the same counts."""
from __future__ import annotations

import json

import numpy as np
import pytest

from model import export_scene, predict
from model.export_colmap import COLMAP_PIXEL_SHIFT
from model.export_glb import OPENCV_TO_GLTF
from model.scene import load_scene
from tests.conftest import SIZE
from tests.view_scenes import write_predictions, write_shard

STRIDE = 4


@pytest.fixture(scope="module")
def gt(scene_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    sample = write_shard(scene_dir, root / "shards" / "kubric-000000.tar", SIZE)
    arrays = write_predictions(sample, root / "pred")
    done = export_scene.main([str(root / "pred"), "export=[colmap,glb]", f"colmap.stride={STRIDE}", f"glb.stride={STRIDE}"])
    return root, sample, arrays, done


def test_colmap_model_reads_back_with_every_visible_frame(gt):
    import pycolmap

    root, sample, arrays, done = gt
    s, h, w = sample["rgb"].shape[:3]
    rec = pycolmap.Reconstruction(str(root / "pred" / "colmap" / "sparse" / "0"))
    assert {p.name for p in (root / "pred" / "colmap" / "sparse" / "0").iterdir()} >= {"cameras.bin", "images.bin", "points3D.bin"}
    assert rec.num_images() == s and rec.num_cameras() == 1  # the generated camera keeps its intrinsics
    assert len(list((root / "pred" / "colmap" / "images").iterdir())) == s
    cam = rec.cameras[1]
    k = sample["intrinsics"][0]
    np.testing.assert_allclose(cam.params, [k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5], rtol=1e-6)
    lengths = np.array([p.track.length() for p in rec.points3D.values()])
    assert rec.num_points3D() == done["colmap"]["points3D"] > 300
    assert lengths.min() >= 2 and lengths.mean() > 0.8 * s  # the static background is seen in (nearly) every frame
    # pose: COLMAP's cam_from_world is the inverse of cam2world
    for t in range(s):
        m = rec.images[t + 1].cam_from_world().matrix()
        np.testing.assert_allclose(m, np.linalg.inv(sample["cam2world"][t].astype(np.float64))[:3], atol=1e-5)
    # frame 0: the point of pixel (row r, col c) is observed at COLMAP's (c + 0.5, r + 0.5)
    tracks0 = arrays["tracks"][0].reshape(-1, 3)
    image0 = rec.images[1]
    checked = 0
    for p2d in image0.points2D:
        if not p2d.has_point3D():
            continue
        xyz = rec.points3D[p2d.point3D_id].xyz
        c, r = np.round(p2d.xy - COLMAP_PIXEL_SHIFT).astype(int)
        assert r % STRIDE == 0 and c % STRIDE == 0
        np.testing.assert_allclose(p2d.xy, [c + 0.5, r + 0.5], atol=1e-3)
        np.testing.assert_allclose(xyz, tracks0[r * w + c], atol=1e-5)
        checked += 1
    assert checked > 300
    # moving objects' points are observed only where they still are where they were at frame 0
    rec.update_point_3d_errors()  # the stored errors are not read back
    assert 0 < rec.compute_mean_reprojection_error() < 0.02
    assert max(p.error for p in rec.points3D.values()) <= 1.0  # colmap.max_motion_px


def test_bundle_adjustment_runs_and_does_not_raise_the_error(gt):
    import pycolmap

    root = gt[0]
    rec = pycolmap.Reconstruction(str(root / "pred" / "colmap" / "sparse" / "0"))
    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    rec.update_point_3d_errors()
    before = rec.compute_mean_reprojection_error()
    assert before > 0
    pycolmap.bundle_adjustment(rec, options)
    rec.update_point_3d_errors()
    assert rec.compute_mean_reprojection_error() <= before + 1e-9
    # and from points pushed off their place it comes back to (nearly) the exact scene
    rng = np.random.default_rng(0)
    for p in rec.points3D.values():
        p.xyz = p.xyz + rng.normal(0.0, 0.01, 3)
    rec.update_point_3d_errors()
    noisy = rec.compute_mean_reprojection_error()
    pycolmap.bundle_adjustment(rec, options)
    rec.update_point_3d_errors()
    assert noisy > 0.5 and rec.compute_mean_reprojection_error() < 0.02


def test_glb_reads_back_with_the_same_counts(gt):
    import trimesh

    root, sample, arrays, done = gt
    s, h, w = sample["rgb"].shape[:3]
    glb = trimesh.load(root / "pred" / "scene.glb", file_type="glb")
    tracks = arrays["tracks"][:, ::STRIDE, ::STRIDE].reshape(s, -1, 3)
    colours = sample["rgb"][0, ::STRIDE, ::STRIDE].reshape(-1, 3)
    names = set(glb.geometry)
    assert names == {"points", "camera_path", *(f"frame_{t:03d}" for t in range(s)), *(f"camera_{t:03d}" for t in range(s))}
    for t in range(s):
        cloud = glb.geometry[f"frame_{t:03d}"]
        ok = np.isfinite(tracks[t]).all(1)
        assert isinstance(cloud, trimesh.PointCloud) and len(cloud.vertices) == ok.sum() == done["glb"]["points_per_frame"]
        np.testing.assert_allclose(cloud.vertices, tracks[t][ok] @ OPENCV_TO_GLTF.T, atol=1e-5)
        np.testing.assert_array_equal(cloud.colors[:, :3], colours[ok])
        frustum = glb.geometry[f"camera_{t:03d}"].vertices  # 8 segments: apex edges, the image rectangle
        assert len(frustum) == 16
        apex = sample["cam2world"][t, :3, 3] @ OPENCV_TO_GLTF.T
        assert (np.linalg.norm(frustum - apex, axis=1) < 1e-5).sum() == 4
    np.testing.assert_allclose(glb.geometry["points"].vertices, glb.geometry["frame_000"].vertices)
    assert len(glb.geometry["camera_path"].vertices) == 2 * (s - 1)


def test_exports_of_shards_and_from_model_predict(gt, tmp_path, capsys):
    import pycolmap

    root, sample = gt[0], gt[1]
    # the ground truth of a shard (out= needed: a shard is no output folder)
    with pytest.raises(SystemExit):
        export_scene.main([str(root / "shards"), "export=glb"])
    assert "pass out=<folder>" in capsys.readouterr().err
    export_scene.main([f"source={root / 'shards'}", f"out={tmp_path / 'gt'}", "export=colmap"])
    assert pycolmap.Reconstruction(str(tmp_path / "gt" / "colmap" / "sparse" / "0")).num_images() == len(sample["rgb"])
    assert not (tmp_path / "gt" / "scene.glb").exists()
    # model.predict export=...: the same files at the end of a run (a tiny random model: whatever
    # it predicts, the files are there and read back)
    frames = tmp_path / "frames"
    frames.mkdir()
    from common.image_files import write_image

    for t in range(3):
        write_image(frames / f"f{t}.png", sample["rgb"][t])
    summary = predict.main([f"input={frames}", "ckpt=none", "model=tiny", f"out={tmp_path / 'pred'}", "long_side=56",
                            "device=cpu", "outputs.video=false", "outputs.mcap=false", "outputs.ply=false",
                            "export=[colmap,glb]"])
    assert set(summary["files"]["exports"]) == {"colmap", "glb"}
    assert json.loads((tmp_path / "pred" / "summary.json").read_text())["files"]["exports"]["glb"]["frames"] == 3
    assert pycolmap.Reconstruction(str(tmp_path / "pred" / "colmap" / "sparse" / "0")).num_images() == 3
    scene = load_scene(tmp_path / "pred")
    assert scene.shape == (3, 56, 56)
    # windowed, the same exports at the end (they used to be skipped there)
    summary = predict.main([f"input={frames}", "ckpt=none", "model=tiny", f"out={tmp_path / 'pred_w'}", "long_side=56",
                            "device=cpu", "outputs.video=false", "outputs.mcap=false", "outputs.ply=false",
                            "window.frames=2", "window.overlap=1", "export=[colmap,glb]"])
    assert summary["window"]["windowed"] and set(summary["files"]["exports"]) == {"colmap", "glb"}
    assert pycolmap.Reconstruction(str(tmp_path / "pred_w" / "colmap" / "sparse" / "0")).num_images() == 3


@pytest.mark.parametrize("argv, message", [
    (["export=[colmap,obj]"], "unknown export obj; choose from colmap, glb"),
    (["source=/nonexistent/pred"], "source /nonexistent/pred does not exist"),
])
def test_bad_exports_are_one_line(argv, message, capsys, gt):
    if not any(a.startswith("source=") for a in argv):
        argv = [str(gt[0] / "pred")] + argv
    with pytest.raises(SystemExit) as exc:
        export_scene.main(argv)
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and err.startswith("error: ") and message in err and "\n" not in err
