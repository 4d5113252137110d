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
consistency:                    # frame-0 depth reprojected into frames 1 and judge_span must agree (last: recorded)
  enabled: true
  tolerance: 0.03
  min_agreement: 0.6
  min_overlap: 50
  judge_span: 4
