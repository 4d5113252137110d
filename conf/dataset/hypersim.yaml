# HyperSim (dataset-formats.md §5). layout preprocessed (CUT3R's preprocess_hypersim.py):
# <root>/[<split>/]<scene>/<cam_NN>/<frame:06d>_{rgb.png, depth.npy (float32 m), cam.npz {intrinsics, pose c2w}}.
# layout raw (the release, unzipped): <root>/[<split>/]ai_VVV_NNN/{images/scene_cam_XX_{final_preview,final_hdf5,
# geometry_hdf5}/frame.IIII.*, _detail/{metadata_scene.csv, cam_XX/camera_keyframe_*.hdf5}} and the published
# camera table at <root>/metadata_camera_parameters.csv (pipeline/sources/hypersim_raw.py).
name: hypersim
root: null
layout: preprocessed            # preprocessed | raw
splits: null
depth_kind: planar              # preprocessed: planar (CUT3R output) | ray (HyperSim's distance to the camera centre)
rgb: tonemap                    # raw: tonemap (frame.IIII.tonemap.jpg) | color_hdf5 (frame.IIII.color.hdf5, tone-mapped here)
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
