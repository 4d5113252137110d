# Virtual KITTI 2 (dataset-formats.md §5). layout raw: <root>/SceneXX/<variation>/frames/{rgb,depth}/Camera_{0,1}/
# {rgb,depth}_%05d.{jpg,png} with extrinsic.txt (world-to-camera), intrinsic.txt and, for dense rigid motion,
# pose.txt + frames/instanceSegmentation/Camera_N/instancegt_%05d.png beside them.
# layout preprocessed (CUT3R): <root>/SceneXX/<variation>/Camera_N/%05d_{rgb.jpg,depth.png,cam.npz}.
# Each camera of each variation is one sequence. There is no built-in sample: root is required.
name: vkitti2
root: null
layout: raw                     # raw | preprocessed
split: train                    # VKITTI2 has no official split; every sequence gets this one
splits: null
cameras: [0, 1]
variations: null                # e.g. [clone, fog]; null = every variation folder
rigid_motion: auto              # auto: dense_rigid samples where pose.txt and instance masks exist; off; require
max_depth_m: 655.0              # 65535 cm (655.35 m) is sky; anything at or beyond this is invalid (0)
window:
  window_length: 48             # the loader draws 12-24-frame clips inside
  window_stride: null           # null = no overlap
  frame_stride: 1               # an int, or [lo, hi]: each window's stride drawn from lo..hi (stable per scene)
  min_window_frames: 12
consistency:                    # depth reprojected between frames chosen by camera motion must agree (static_windows.py)
  enabled: true
  tolerance: 0.03
  min_agreement: 0.6
  min_overlap: 50
  min_baseline: 0.05            # a pair is far enough apart at this share of the median depth ...
  min_rotation_deg: 5.0         # ... or this rotation
  scene_anchors: 3              # per-scene pairs (source resolution), besides each window's
  max_gravity_angle_deg: 30.0   # readers with a known world down (Waymo): camera y within this of it
rigid_check:                    # moving cars' frame-0 points carried by their poses must land on later depth
  enabled: true
  tolerance: 0.05
  min_agreement: 0.8
  min_overlap: 50
