"""ARKitScenes reader: raw (rotated sensor frames, world-to-camera .traj, .pincam, mm depth) and CUT3R layout."""

import numpy as np
import pytest

from common import geometry as geo
from pipeline.sources.arkitscenes import sky_from_poses
from pipeline.sources.conversions import rotate_image, rotate_upright
from pipeline.static_windows import reprojection_agreement

from . import fake_datasets as fd
from . import readers_common as rc
from .conftest import reader

HW = (84, 112)  # upright; the sensor frames are 112 x 84 portrait-turned
N = 5


def run(root, out, **dataset):
    # make_rigid_scene's world is not z-up, so these scenes take their turn from metadata.csv;
    # the z-up videos below derive it from the poses.
    return rc.run(rc.config(root, out, "arkitscenes", {"layout": "raw", "sky_from": "metadata",
                                                       "window": {"window_length": N, "min_window_frames": 2}},
                            **dataset))


@pytest.fixture(scope="module")
def upright():
    return fd.make_rigid_scene(N, HW, with_object=False, sky=False,
                               K=np.array([[80.0, 0, 54.3], [0, 81.0, 42.1], [0, 0, 1]]))


def check_upright(s, sc):
    np.testing.assert_allclose(s["intrinsics"][0], sc.K, atol=1e-4)
    np.testing.assert_allclose(s["depth"] * s["meta"]["scale_factor"], sc.depth, atol=6e-4)
    frac, n = reprojection_agreement(s["depth"].astype(np.float64), s["intrinsics"].astype(np.float64),
                                     s["cam2world"].astype(np.float64), 0, N - 1, 0.03)
    assert n > 3000 and frac > 0.97
    w = np.asarray(s["meta"]["world_from_source"])
    expect = w[None] @ sc.c2w
    expect[:, :3, :3] *= s["meta"]["scale_factor"]
    np.testing.assert_allclose(s["cam2world"], expect, atol=2e-5)


def test_raw_rotated_frames_come_out_upright(upright, tmp_path):
    fd.write_arkitscenes_raw(tmp_path / "raw", "Training", "41069021", upright, sky="Left")
    result, rep, got = run(tmp_path / "raw", tmp_path / "out")
    assert result.failed == 0 and list(got) == ["41069021"]
    s = got["41069021"]
    assert s["rgb"].shape == (N, 84, 112, 3) and s["meta"]["split"] == "train"
    assert s["meta"]["source"]["sky_direction"] == "Left" and s["meta"]["source"]["quarter_turns_cw"] == 1
    check_upright(s, upright)
    assert np.abs(s["rgb"].astype(int) - upright.rgb).mean() < 4  # JPEG only: the pixels are upright too


def test_rotation_helpers_agree_with_the_pixels(upright):
    k_raw, c2w_raw, rgb_raw, depth_raw = fd.arkit_raw_from_upright(upright)
    k, c2w, hw = rotate_upright(k_raw, c2w_raw, depth_raw.shape[1:], 1)
    assert hw == HW
    np.testing.assert_allclose(k, upright.K, atol=1e-9)
    np.testing.assert_allclose(c2w, upright.c2w, atol=1e-9)
    np.testing.assert_array_equal(rotate_image(depth_raw[0], 1), upright.depth[0])
    # Four quarter turns are the identity; a half turn maps the principal point through the centre.
    k4, c4, _ = rotate_upright(k_raw, c2w_raw, depth_raw.shape[1:], 4)
    np.testing.assert_allclose(k4, k_raw) and np.testing.assert_allclose(c4, c2w_raw)
    k2, _, _ = rotate_upright(upright.K, upright.c2w[0], HW, 2)
    np.testing.assert_allclose(k2[:2, 2], [HW[1] - 1 - upright.K[0, 2], HW[0] - 1 - upright.K[1, 2]])


def test_preprocessed_layout(upright, tmp_path):
    fd.write_arkitscenes_preprocessed(tmp_path / "pre" / "Test" / "42445781", upright)
    result, _, got = run(tmp_path / "pre", tmp_path / "out", layout="preprocessed")
    assert result.failed == 0 and got["42445781"]["meta"]["split"] == "test"
    check_upright(got["42445781"], upright)


def test_bad_and_flipped_input_fails_per_scene(upright, tmp_path):
    root = tmp_path / "raw"
    fd.write_arkitscenes_raw(root, "Training", "good", upright)
    fd.write_arkitscenes_raw(root, "Training", "c2wtraj", upright, traj_c2w=True)  # pose direction flipped
    v = fd.write_arkitscenes_raw(root, "Training", "badpincam", upright)
    next((v / "lowres_wide_intrinsics").iterdir()).write_text("256 192 nan\n")
    v = fd.write_arkitscenes_raw(root, "Training", "nosky", upright)
    (root / "metadata.csv").write_text("\n".join(ln for ln in (root / "metadata.csv").read_text().splitlines()
                                                 if not ln.startswith("nosky")) + "\n")
    result, rep, got = run(root, tmp_path / "out")
    assert list(got) == ["good"] and result.failed == 3
    assert "pose direction" in rep["c2wtraj"]["reason"]
    assert "expected 'width height fx fy cx cy'" in rep["badpincam"]["reason"]
    assert "sky_direction None" in rep["nosky"]["reason"]


# --------------------------------------------------------------------------- raw videos as released: 60 fps, 10 Hz poses


def read_video(root, **options):
    src = reader("arkitscenes", root, **options)
    (ref,) = src.list_scenes()
    return src.read_scene(ref)


def camera_errors(scene, video, turns=1):
    """Per kept frame: (rotation error deg, centre error m) against the analytic camera at the frame's timestamp."""
    ts = np.asarray(scene.frame_ids)
    _, truth, _ = rotate_upright(np.repeat(video.K[None], len(ts), 0), video.truth(ts), video.hw, turns)
    rot = np.array([geo.rotation_angle_deg(a[:3, :3].T @ b[:3, :3]) for a, b in zip(scene.cam2world, truth)])
    return rot, np.linalg.norm(scene.cam2world[:, :3, 3] - truth[:, :3, 3], axis=1)


def test_60fps_frames_between_10hz_poses_get_the_camera_of_their_instant(tmp_path):
    video = fd.write_arkitscenes_video(tmp_path, "Training", "47331", fps=60, pose_hz=10, duration_s=1.0)
    scene = read_video(tmp_path)
    rep = scene.extra_meta["report"]
    # Poses start 2.3 ms after the first frame and end at t0 + 0.9023: frame 0 and the last five are
    # outside the trajectory and are dropped, never extrapolated; every other frame is interpolated.
    assert rep["frames"] == 60 and rep["kept"] == 54 and rep["interpolated"] == 54
    assert rep["dropped_without_pose"] == 6 and scene.frame_ids[0] == video.frame_ts[1]
    assert scene.frame_ids[-1] == video.frame_ts[54]
    rot, centre = camera_errors(scene, video)
    assert rot.max() < 0.01 and centre.max() < 1e-4
    # The nearest pose within 3 frame periods (the old 0.05 s) carries the stale camera this replaces.
    stale = read_video(tmp_path, pose_sync="nearest", pose_tolerance_frames=3.0)
    rot_stale, _ = camera_errors(stale, video)
    assert stale.extra_meta["report"]["kept"] == 58 and rot_stale.max() > 0.3
    # Nearest within half a frame period: only the frames next to a pose, 2.3 ms (0.02 deg) off.
    near = read_video(tmp_path, pose_sync="nearest")
    assert near.extra_meta["report"]["nearest_pose"] == 10 and near.extra_meta["report"]["dropped_without_pose"] == 50
    rot_near, _ = camera_errors(near, video)
    assert rot_near.max() < 0.025


def test_10hz_video_and_a_trajectory_gap_are_not_bridged(tmp_path):
    video = fd.write_arkitscenes_video(tmp_path, "Training", "10hz", fps=10, pose_hz=10, duration_s=2.0,
                                       pose_offset_s=-0.0004)
    scene = read_video(tmp_path)
    rot, _ = camera_errors(scene, video)
    # The last frame is 0.4 ms after the last pose: dropped, not extrapolated.
    assert scene.extra_meta["report"]["kept"] == 19 and rot.max() < 0.01
    traj = video.folder / "lowres_wide.traj"
    lines = traj.read_text().splitlines()
    traj.write_text("\n".join(lines[:5] + lines[12:]) + "\n")  # tracking lost for 0.7 s
    gap = read_video(tmp_path)
    assert gap.extra_meta["report"]["dropped_without_pose"] == 7 + 1  # frames 5..11, inside the gap; the last


def test_missing_files_skip_their_frame_and_a_1ms_off_pincam_is_matched(tmp_path):
    video = fd.write_arkitscenes_video(tmp_path, "Training", "41125", fps=60, duration_s=0.5,
                                       no_depth=(3, 7), no_pincam=(11,), pincam_off_ms={5: 1, 9: -1})
    scene = read_video(tmp_path)
    rep = scene.extra_meta["report"]
    assert rep["missing_depth"] == 2 and rep["missing_intrinsics"] == 1 and rep["intrinsics_1ms_off"] == 2
    kept = set(scene.frame_ids)
    assert {video.frame_ts[i] for i in (3, 7, 11)}.isdisjoint(kept) and {video.frame_ts[i] for i in (5, 9)} <= kept
    assert rep["kept"] == len(kept) == rep["frames"] - rep["dropped_without_pose"] - 3


def test_sky_direction_comes_from_the_poses_and_disagreement_is_recorded(tmp_path):
    cam = fd.room_camera()
    up = fd.MovingCamera(cam.R0 @ fd.UPRIGHT_TO_RAW.T, cam.c0, cam.omega_deg_s, cam.velocity)  # sensor held upright
    turn = lambda q: fd.MovingCamera(up.R0 @ np.linalg.matrix_power(fd.UPRIGHT_TO_RAW.T, q), up.c0,  # noqa: E731
                                     up.omega_deg_s, up.velocity)
    # A sensor image turned q x 90 deg counter-clockwise from upright has its sky on the left for q=1, ...
    for q, sky in enumerate(["Up", "Right", "Down", "Left"]):
        assert sky_from_poses(turn(q).c2w(np.linspace(0, 1, 5))) == sky
    fd.write_arkitscenes_video(tmp_path / "a", "Training", "wrongsky", duration_s=0.5, sky_meta="Up")
    fd.write_arkitscenes_video(tmp_path / "a", "Training", "nosky", duration_s=0.5, sky_meta=None)
    fd.write_arkitscenes_video(tmp_path / "a", "Training", "down", duration_s=0.5, camera=turn(2), sky_meta="Down")
    result, rep, got = run(tmp_path / "a", tmp_path / "out", sky_from="poses",
                           window={"window_length": 4, "frame_stride": 6, "min_window_frames": 2})
    assert result.failed == 0 and sorted(got) == ["down", "nosky", "wrongsky"]
    assert rep["wrongsky"]["report"]["sky_disagrees"] and rep["wrongsky"]["report"]["sky_direction"] == "Left"
    assert rep["nosky"]["report"]["sky_direction_metadata"] is None and not rep["nosky"]["report"]["sky_disagrees"]
    assert rep["down"]["report"]["sky_direction"] == "Down" and not rep["down"]["report"]["sky_disagrees"]
    src = reader("arkitscenes", tmp_path / "a")
    for ref in src.list_scenes():  # upright after the turn: the camera's y axis points down the z-up world
        assert (src.read_scene(ref).cam2world[:, :3, 1] @ [0, 0, -1.0] > 0.9).all()
    _, rep_meta, _ = run(tmp_path / "a", tmp_path / "out2", sky_from="metadata")
    assert "sky_direction None" in rep_meta["nosky"]["reason"]


def test_report_counts_frames_per_video(tmp_path):
    fd.write_arkitscenes_video(tmp_path, "Training", "v60", fps=60, duration_s=1.0, no_depth=(20,))
    result, rep, got = run(tmp_path, tmp_path / "out", sky_from="poses",
                           window={"window_length": 4, "frame_stride": 6, "min_window_frames": 2})
    assert result.failed == 0
    assert rep["v60"]["report"] == {**rep["v60"]["report"], "frames": 60, "kept": 53, "interpolated": 53,
                                    "dropped_without_pose": 6, "missing_depth": 1}
    for s in got.values():
        assert s["meta"]["report"]["kept"] == 53


def test_flipped_pose_direction_fails_a_60fps_video(tmp_path):
    fd.write_arkitscenes_video(tmp_path, "Training", "good", fps=60, duration_s=1.5)
    fd.write_arkitscenes_video(tmp_path, "Training", "c2w", fps=60, duration_s=1.5, traj_c2w=True)
    result, rep, got = run(tmp_path, tmp_path / "out", sky_from="poses",
                           window={"window_length": 4, "frame_stride": 6, "min_window_frames": 2})
    assert list(got) == ["good"] and result.failed == 1
    assert "pose direction" in rep["c2w"]["reason"] and "scene frames" in rep["c2w"]["reason"]
