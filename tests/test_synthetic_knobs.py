"""pipeline.synthetic.make_scene's difficulty knobs change only what they name."""
import numpy as np

from pipeline import synthetic


def test_defaults_are_the_built_in_sample():
    a = synthetic.make_scene(5)
    b = synthetic.make_scene(5, camera_distance=7.5, camera_speed=1.0, angular_speed=(0.05, 0.15),
                             object_scale=(0.8, 1.3), object_speed=1.0)
    np.testing.assert_array_equal(a.camera_positions, b.camera_positions)
    for oa, ob in zip(a.objects, b.objects):
        np.testing.assert_array_equal(oa.positions, ob.positions)
        np.testing.assert_array_equal(oa.rotations, ob.rotations)


def test_static_camera_and_faster_objects():
    base = synthetic.make_scene(5, num_static=1, num_dynamic=1)
    scene = synthetic.make_scene(5, num_static=1, num_dynamic=1, camera_speed=0.0, camera_distance=5.0,
                                 object_speed=3.0, angular_speed=(0.0, 0.0))
    np.testing.assert_allclose(scene.camera_positions, scene.camera_positions[:1].repeat(len(scene.camera_positions), 0))
    assert np.isclose(np.hypot(*scene.camera_positions[0, :2]), 5.0)
    moving = scene.objects[1]
    assert moving.is_dynamic and not scene.objects[0].is_dynamic
    step, step_base = np.diff(moving.positions, axis=0), np.diff(base.objects[1].positions, axis=0)
    np.testing.assert_allclose(step, 3.0 * step_base, atol=1e-12)  # same draws, three times the speed
    np.testing.assert_allclose(moving.rotations, moving.rotations[:1].repeat(len(moving.rotations), 0), atol=1e-12)
    # The static object and the object sizes do not depend on the motion knobs.
    np.testing.assert_array_equal(scene.objects[0].positions, base.objects[0].positions)
    assert scene.objects[1].scale == base.objects[1].scale
