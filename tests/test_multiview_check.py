"""The stage III multi-view check: pairs chosen by camera motion, the gravity guard, and each pose
convention mistake caught at 10 and 60 fps and for side cameras."""
import dataclasses

import numpy as np
import pytest

from common import geometry as geo
from pipeline.sources.base import SceneError
from pipeline.static_windows import check_gravity, iter_static_samples, moved_partner, reprojection_agreement
from pipeline.windows import TrackScene

from . import fake_datasets as fd
from .conftest import reader

CONSISTENCY = reader("waymo").options.consistency  # conf/dataset/waymo.yaml's
HW = (42, 56)
K = np.array([[44.0, 0, 27.5], [0, 44.0, 20.5], [0, 0, 1.0]])
SIDE = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # OpenCV camera looking along world +y (left of the car)
FLIPS = {
    "pose direction": lambda c2w: geo.invert_se3(c2w),  # world-to-camera read as camera-to-world
    "transposed rotation": lambda c2w: geo.se3(np.swapaxes(c2w[:, :3, :3], 1, 2), c2w[:, :3, 3]),
    "OpenGL axes": lambda c2w: c2w @ geo.GL_TO_CV,  # a Blender/OpenGL camera read as OpenCV
    "Waymo axes": lambda c2w: c2w @ fd.WAYMO_AXES,  # Waymo's x-forward camera read as OpenCV
}


def room(fps: float, seconds: float = 2.0):
    """ARKitScenes-like handheld video: 8 deg/s pan, 0.3 m/s walk in a z-up room."""
    cam = fd.room_camera(raw=False)
    c2w = cam.c2w(np.arange(int(fps * seconds)) / fps)
    return c2w, *fd.render_room(K, HW, c2w)


def street(rotation: np.ndarray, fps: float = 10.0, seconds: float = 2.0):
    """Waymo-like drive at 10 m/s along world +x; `rotation`: the camera's c2w rotation (level)."""
    cam = fd.MovingCamera(rotation, np.array([0.0, 0.0, 1.8]), np.array([0.0, 0.0, 1.5]), np.array([10.0, 0, 0]))
    c2w = cam.c2w(np.arange(int(fps * seconds)) / fps)
    return c2w, *fd.render_room(K, HW, c2w, box=fd.STREET, open_top=True)


SCENES = {"room 10 fps": lambda: room(10), "room 60 fps": lambda: room(60),
          "street front camera": lambda: street(fd.LEVEL_CAMERA), "street side camera": lambda: street(SIDE)}


@pytest.fixture(scope="module")
def scenes():
    return {name: make() for name, make in SCENES.items()}


def track_scene(c2w, depth, rgb) -> TrackScene:
    t = c2w.shape[0]
    return TrackScene(dataset="check", scene_id="s", split="train", num_frames=t, source_hw=HW,
                      intrinsics=np.repeat(K[None], t, 0), cam2world=c2w, load_rgb=lambda idx: rgb[idx],
                      load_depth=lambda idx: depth[idx].astype(np.float32), frame_ids=list(range(t)))


def samples(scene, world_down=None, window_length=12):
    opts = reader("waymo", long_side=56, window={"window_length": window_length, "min_window_frames": 2}).options
    return list(iter_static_samples(scene, opts, world_down=world_down))


@pytest.mark.parametrize("name", list(SCENES))
def test_correct_scenes_pass(scenes, name):
    down = np.array([0, 0, -1.0]) if name.startswith("street") else None
    out = samples(track_scene(*scenes[name]), world_down=down)
    check = out[0].meta["multiview_check"]
    # The street's road and far wall are seen at grazing angles on 56 x 42 pixels: 3 % misses near the horizon.
    floor = 0.7 if name == "street front camera" else 0.95
    assert check["scene"]["pairs"] and all(p["judged"] and p["agreement"] > floor for p in check["scene"]["pairs"])
    assert all(p["moved"] for p in check["scene"]["pairs"])
    if down is not None:
        assert check["scene"]["gravity"]["median_deg"] < 1.0


@pytest.mark.parametrize("flip", list(FLIPS))
@pytest.mark.parametrize("fps", [10, 60])
def test_depth_check_catches_each_convention_mistake_at_10_and_60_fps(scenes, flip, fps):
    c2w, depth, rgb = scenes[f"room {fps} fps"]
    with pytest.raises(SceneError, match="pose direction, camera axes"):
        samples(track_scene(FLIPS[flip](c2w), depth, rgb))


def test_frames_next_to_each_other_do_not_expose_a_mistake_on_60fps_video(scenes):
    """Why pairs are chosen by motion: 1/60 s apart, a transposed rotation still agrees."""
    c2w, depth, _ = scenes["room 60 fps"]
    bad = FLIPS["transposed rotation"](c2w)
    near, _ = reprojection_agreement(depth.astype(np.float64), np.repeat(K[None], len(c2w), 0), bad, 0, 1, 0.03)
    j, motion = moved_partner(bad, 0, depth[0], CONSISTENCY)
    far, _ = reprojection_agreement(depth.astype(np.float64), np.repeat(K[None], len(c2w), 0), bad, 0, j, 0.03)
    assert near > 0.6 and far < 0.6 and motion["moved"] and j > 6


@pytest.mark.parametrize("flip", list(FLIPS))
@pytest.mark.parametrize("camera", ["front", "side"])
def test_waymo_cameras_with_each_mistake_fail_front_and_side(scenes, flip, camera):
    c2w, depth, rgb = scenes[f"street {camera} camera"]
    with pytest.raises(SceneError, match="pose direction|camera axes"):
        samples(track_scene(FLIPS[flip](c2w), depth, rgb), world_down=np.array([0, 0, -1.0]))


def test_side_camera_depth_cannot_tell_waymo_axes_but_gravity_can(scenes):
    """A side camera facing building fronts: the depth check passes unconverted axes, the guard does not."""
    c2w, depth, rgb = scenes["street side camera"]
    bad = FLIPS["Waymo axes"](c2w)
    out = samples(track_scene(bad, depth, rgb))  # no world down: depth alone is fooled
    assert all(p["agreement"] > 0.6 for p in out[0].meta["multiview_check"]["scene"]["pairs"])
    with pytest.raises(SceneError, match="from the world's down"):
        check_gravity(bad, np.array([0, 0, -1.0]), 30.0)
    tilted = c2w @ geo.se3(geo.Rotation.from_euler("x", -20, degrees=True).as_matrix(), np.zeros(3))
    assert check_gravity(tilted, np.array([0, 0, -1.0]), 30.0)["median_deg"] == pytest.approx(20.0)


def test_pairs_are_chosen_by_motion_not_index():
    c2w = fd.room_camera(raw=False, pan_deg_s=8.0, speed=0.0).c2w(np.arange(120) / 60)
    depth = np.full(HW, 4.0)
    j, motion = moved_partner(c2w, 0, depth, dataclasses.replace(CONSISTENCY, min_rotation_deg=5.0, min_baseline=10.0))
    # 8 deg/s: 5 deg after 0.625 s, frame 38 at 60 fps
    assert j == 38 and motion["rotation_deg"] == pytest.approx(38 / 60 * 8, rel=1e-6) and motion["moved"]
    still = np.repeat(c2w[:1], 10, 0)
    j, motion = moved_partner(still, 0, depth, CONSISTENCY)
    assert not motion["moved"]


def test_large_frames_are_judged_on_a_pixel_grid(scenes):
    c2w, depth, _ = scenes["room 10 fps"]
    ks = np.repeat(K[None], len(c2w), 0)
    full = reprojection_agreement(depth.astype(np.float64), ks, c2w, 0, 7, 0.03)
    grid = reprojection_agreement(depth.astype(np.float64), ks, c2w, 0, 7, 0.03, pixel_stride=3)
    assert grid[1] == pytest.approx(full[1] / 9, rel=0.15) and grid[0] == pytest.approx(full[0], abs=0.03)
    bad = FLIPS["transposed rotation"](c2w)
    assert reprojection_agreement(depth.astype(np.float64), ks, bad, 0, 7, 0.03, pixel_stride=3)[0] < 0.6
