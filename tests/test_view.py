"""model.view without a browser: what it draws of a generated scene (known tracks, instances as
motion bases), the panel's settings, the shard source, the page export and its errors."""
from __future__ import annotations

import numpy as np
import pytest

from model import view
from model.scene import load_scene
from common import cli
from common.drawing import base_colours
from tests.conftest import JPEG_QUALITY, SIZE
from tests.view_scenes import write_predictions, write_shard


@pytest.fixture(scope="module")
def sources(scene_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    sample = write_shard(scene_dir, root / "shards" / "kubric-000000.tar", SIZE)
    arrays = write_predictions(sample, root / "pred")
    return root, sample, arrays


def test_scene_view_draws_the_tracks_with_their_colours(sources):
    root, sample, arrays = sources
    v = view.SceneView(load_scene(root / "pred"), seed=0)
    s, h, w = sample["rgb"].shape[:3]
    inst = sample["instance_map"].reshape(-1)
    assert set(v.colours) == {"image", "base", "pca", "group"} and v.num_bases == inst.max() + 1
    assert v.draw_modes() == ["tracks", "depth"]
    order = np.sort(v.track_order[:500])  # the first 500 of the draw order, in memory order
    xyz, rgb, total = v.points(3, "tracks", "base", 500)
    assert total == np.isfinite(arrays["tracks"][0]).all(-1).sum() and len(xyz) == 500
    np.testing.assert_allclose(xyz, arrays["tracks"][3].reshape(-1, 3)[order], atol=1e-6)
    np.testing.assert_array_equal(rgb, base_colours(v.num_bases)[inst[order]])  # argmax of one-hot = instance
    _, rgb, _ = v.points(3, "tracks", "image", 500)
    np.testing.assert_array_equal(rgb, sample["rgb"][0].reshape(-1, 3)[order])
    # a base switched off: its points are not drawn
    off = np.ones(v.num_bases, bool)
    off[0] = False
    xyz, _, total = v.points(0, "tracks", "image", 10**9, bases=off)
    assert total == len(xyz) == (inst != 0).sum()
    # the frame's own depth points, coloured by its own image
    xyz, rgb, total = v.points(5, "depth", "base", 10**9)
    assert total == (sample["depth"][5] > 0).sum() == len(xyz)
    # tails: `length` segments per track once t >= length
    seg, col = v.tails(6, count=20, length=4, colour="image")
    assert seg.shape == (80, 2, 3) and col.shape == (80, 2, 3)
    np.testing.assert_allclose(seg[-20:, 1], arrays["tracks"][6].reshape(-1, 3)[v.track_order[:20]], atol=1e-6)
    assert v.tails(0, 20, 4, "image")[0].shape == (0, 2, 3)


def test_shards_show_ground_truth_with_instances(sources):
    root, sample, _ = sources
    sc = load_scene(root / "shards", sample=sample["__key__"])
    assert sc.kind == "ground truth" and sc.instances is not None
    v = view.SceneView(sc)
    assert set(v.colours) == {"image", "instance"}
    with pytest.raises(cli.UsageError, match="no sample 3"):
        load_scene(root / "shards", sample=3)


def test_viewer_panel_and_page_export(sources, tmp_path, capsys):
    root, sample = sources[0], sources[1]
    viewer = view.run(view.config([str(root / "pred"), "port=0", "max_points=2000", "tails.count=10"]))
    try:
        assert "drawing 2,000 of 12,544 tracked frame-0 points" in viewer.info.content
        assert len(viewer.cloud.points) == 2000 and len(viewer.frustums) == 8
        viewer.frame.value = 7  # the slider redraws
        assert "Frame 7" in viewer.info.content and viewer.tail_lines is not None
        viewer.draw_mode.value = "depth"
        assert "depth points" in viewer.info.content
        viewer.bases[0].value = False
        viewer.draw_mode.value = "tracks"
        # play: the slider advances at the panel's fps
        import threading

        stop, seen = threading.Event(), set()
        player = threading.Thread(target=viewer.play_forever, args=(stop,))
        viewer.fps.value, viewer.playing.value = 50.0, True
        player.start()
        for _ in range(200):
            seen.add(int(viewer.frame.value))
            if len(seen) >= 3:
                break
            stop.wait(0.02)
        stop.set()
        player.join()
        assert len(seen) >= 3
        moving = int((sample["instance_map"] != 0).sum())  # base 0 = the background (one-hot on the instance)
        assert f"drawing 2,000 of {moving:,} tracked" in viewer.info.content and len(viewer.cloud.points) == 2000
    finally:
        viewer.server.stop()
    assert "viewer at http://localhost:" in capsys.readouterr().out
    view.main([str(root / "pred"), f"export={tmp_path / 'page'}", "export_points=3000"])
    page = (tmp_path / "page" / "index.html").read_text()
    assert "window.__VISER_EMBED_DATA__=" in page and page.count("<script") >= 2
    assert "index.html" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["/nonexistent"], "source /nonexistent does not exist"),
    (["/tmp", "colour=rainbow"], "unknown colour 'rainbow'; choose from image, base, pca, group, instance"),
    (None, "holds neither predictions.npz nor shard .tar files"),
    (["/tmp", "prot=1"], "unknown key 'prot'"),
])
def test_bad_sources_are_one_line(argv, message, capsys, tmp_path):
    argv = argv or [str(tmp_path)]  # a folder with neither predictions nor shards
    with pytest.raises(SystemExit) as exc:
        view.main(argv)
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and err.startswith("error: ") and message in err and "\n" not in err


def test_sparse_track_shards_keep_their_visibility(sources, tmp_path):
    import webdataset as wds

    from model.export_colmap import observations
    from pipeline import shards

    _, sample, arrays = sources
    s, h, w = sample["rgb"].shape[:3]
    rng = np.random.default_rng(2)
    rows, cols = np.mgrid[4:h:8, 4:w:8].reshape(2, -1)
    xyz = arrays["tracks"][:, rows, cols]
    valid, vis = rng.random((s, rows.size)) > 0.1, rng.random((s, rows.size)) > 0.3
    valid[0] = vis[0] = True
    meta = {k: sample["meta"][k] for k in ("dataset", "scene_id", "split", "scale_factor", "frame_indices")}
    sparse = shards.Sample(key="sparse_scene_000", meta=dict(meta, motion="sparse_tracks"), rgb=sample["rgb"],
                           depth=sample["depth"], intrinsics=sample["intrinsics"], cam2world=sample["cam2world"],
                           tracks={"track_uv": np.stack([cols, rows], 1) + 0.2, "track_xyz": xyz,
                                   "track_valid": valid, "track_vis": vis})
    with wds.TarWriter(str(tmp_path / "sparse.tar")) as writer:
        writer.write(shards.encode_sample(sparse, JPEG_QUALITY))
    sc = load_scene(tmp_path / "sparse.tar")
    np.testing.assert_array_equal(sc.track_pixels, rows * w + cols)
    np.testing.assert_array_equal(sc.track_vis, vis & valid)
    assert np.isnan(sc.tracks[~valid]).all() and np.allclose(sc.tracks[valid], xyz[valid], atol=1e-6)
    xyz_drawn, _, total = view.SceneView(sc).points(0, "tracks", "image", 10**6)
    assert total == rows.size == len(xyz_drawn)
    # COLMAP observations only where the shard says the track is visible
    idx, observed, _ = observations(sc, stride=4, depth_tolerance=0.03, max_motion_px=1.0, min_observations=1)
    assert idx.size == rows.size  # a stride thins dense tracks only
    assert not (observed & ~sc.track_vis[:, idx]).any() and observed.sum() > 0.5 * sc.track_vis[:, idx].sum()
