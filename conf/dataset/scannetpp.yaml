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
consistency:                    # frame-0 depth reprojected into frames 1 and judge_span must agree (last: recorded)
  enabled: true
  tolerance: 0.03
  min_agreement: 0.6
  min_overlap: 50
  judge_span: 4
