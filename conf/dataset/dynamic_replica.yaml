# Dynamic Replica (dataset-formats.md §4): <root>/<split>/frame_annotations_<split>.jgz and
# <seq>_source_{left,right}/{images,depths,masks,trajectories}/ (trajectories: left view only).
# There is no built-in sample: root is required.
name: dynamic_replica
root: null
splits: null                    # e.g. [train, valid, test]; null = every folder with frame_annotations_<name>.jgz
window_length: 48
window_stride: null
frame_stride: 1
min_window_frames: 12
min_valid_points: 0
min_track_length: 2
min_motion: 0.0
motion_threshold: 0.01
max_tracks: 20000             # ~23k mesh vertices per sequence
max_reprojection_px: 2.0      # stored 2D tracks vs the 3D tracks projected with the stored camera (median, frame 0)
density_level: window         # min_valid_points counted per window (scene: per scene, see stereo4d.yaml)
alignment:
  mode: check
  max_rms_residual: 0.02
  max_rotation_deg: 1.0
  max_translation: 0.02
  min_points: 50
