# HyperSim as CUT3R's preprocess_hypersim.py writes it (dataset-formats.md §5):
# <root>/[<split>/]<scene>/<cam_NN>/<frame:06d>_{rgb.png, depth.npy (float32 m), cam.npz {intrinsics, pose c2w}}.
# The raw HDF5 release is not read (it would need h5py).
name: hypersim
root: null
layout: preprocessed
splits: null
depth_kind: planar              # planar (CUT3R output) | ray (HyperSim's distance to the camera centre)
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
