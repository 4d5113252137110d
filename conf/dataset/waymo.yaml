# Waymo Open as DUSt3R/CUT3R's preprocess_waymo.py writes it (dataset-formats.md §5):
# <root>/[<split>/]<segment>/<frame:05d>_<cam>.{jpg, exr (float32 sparse LiDAR z, 0 = none), npz {intrinsics,
# cam2world, distortion}}. Each camera of a segment is one sequence. Raw tfrecords are not read.
name: waymo
root: null
layout: preprocessed
splits: null
cameras: [1, 2, 3, 4, 5]
pose_axes: opencv               # opencv (CUT3R applied inv(axes)) | waymo (poses in Waymo's x-forward camera frame)
window:
  window_length: 48             # frames per sample; the loader draws 12-24-frame clips inside
  window_stride: null           # null = no overlap
  frame_stride: 1                     # an int, or [lo, hi]: each window's stride drawn from lo..hi (stable per scene)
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
