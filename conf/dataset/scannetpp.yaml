# ScanNet++ as CUT3R's preprocess_scannetpp.py writes it (dataset-formats.md §5):
# <root>/[<split>/]<scene>/{images/*.jpg, depth/*.png (uint16 mm), scene_metadata.npz (images, trajectories c2w,
# intrinsics in COLMAP +0.5 px convention)}. DSLR (DSC*) and iPhone (frame_*) images are separate sequences.
name: scannetpp
root: null
layout: preprocessed            # the only layout (raw DSLR has no depth; CUT3R renders it from the mesh)
splits: null
collections: [dslr, iphone]
colmap_half_pixel: true         # subtract the 0.5 px CUT3R added to cx, cy
window:
  window_length: 48             # frames per sample; the loader draws 12-24-frame clips inside
  window_stride: null           # null = no overlap
  frame_stride: [1, 3]                # [lo, hi]: each window's stride drawn from lo..hi (stable per scene), or an int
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
