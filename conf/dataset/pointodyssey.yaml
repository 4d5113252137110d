# PointOdyssey (dataset-formats.md §3): <root>/<split>/<seq>/{rgbs/rgb_%05d.jpg, depths/depth_%05d.png,
# masks/, anno.npz (or v1.0 annot.npz), info.npz}. There is no built-in sample: root is required.
name: pointodyssey
root: null
splits: null                    # e.g. [train, val]; null = every split folder found
skip_prefixes: [character, gso_in_big, gso_out_big]   # released without 3D trajectories (SM4RT DATA_PREPARATION.md)
window_length: 48
window_stride: null           # null = no overlap
frame_stride: 1
min_window_frames: 12
min_valid_points: 0           # keep windows with more than this many frame-0 tracks
min_track_length: 2
min_motion: 0.0
motion_threshold: 0.01
max_tracks: 20000             # PointOdyssey has up to ~10^5 tracks; bounds a sample's size
max_reprojection_px: 2.0      # trajs_2d vs trajs_3d projected with the stored camera (median, frame 0)
density_level: window         # min_valid_points counted per window (scene: per scene, see stereo4d.yaml)
alignment:                      # frame-0 tracks fitted onto frame-0 depth, checked against the stored camera
  mode: check
  max_rms_residual: 0.02
  max_rotation_deg: 1.0
  max_translation: 0.02
  min_points: 50
