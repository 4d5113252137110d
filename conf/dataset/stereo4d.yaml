# Stereo4D as released (dataset-formats.md §2): <root>/npz/[<split>/]<name>.npz and the rectified
# left eye that the official rectify.py writes, <root>/processed/<name>/<name>-left_rectified.mp4
# (or a folder <name>-left_rectified/ of frame images). There is no built-in sample: root is required.
name: stereo4d
root: null
splits: null                    # e.g. [train]; null = every split found (npz/<split>/, else default_split)
default_split: train            # split of npz files directly under npz/
hfov_deg: 60.0                  # rectify.py's crop: fx = fy = W/2 / tan(hfov/2), principal point (W/2-0.5, H/2-0.5)
# Window and filter settings are flat: dataset.<name>=VALUE (`window:` / `filters:` sections of these
# names are read too, from Python configs or `+dataset.filters.<name>=`; the same setting twice with
# different values is an error; see pipeline/windows.py).
window_length: 48             # frames per sample; the loader draws 12-24-frame clips with strides inside
window_stride: null           # source frames between window starts; null = window_length * frame_stride (no overlap)
frame_stride: 1
min_window_frames: 12         # a clip shorter than one window gives one window if it has this many frames
min_valid_points: 10000       # paper §4.2: "we filter high-quality data with denser annotations (>10K valid
                              # points per scene)": keep scenes with MORE than this many valid points
density_level: scene          # scene (the paper): valid points = tracks observed inside the image in >=
                              # min_track_length frames of the whole clip, and a window then needs any track;
                              # window: counted per window at its first frame (the earlier default, kept as an option)
min_track_length: 2           # frames a track must be observed in (of the clip / of the window)
min_motion: 0.0               # least fraction of tracks moving more than motion_threshold (0 = off)
motion_threshold: 0.01        # of the mean track distance
max_tracks: null              # cap on stored tracks per sample (evenly spaced); null = all
max_reprojection_px: 2.0      # stored 2D tracks vs 3D tracks projected (median, frame 0); Stereo4D stores no 2D tracks
alignment:
  mode: pose                    # no dense depth: the released camera2world is used as is
  max_rms_residual: 0.02         # the thresholds apply with mode check | fit (frame-0 tracks fitted onto depth)
  max_rotation_deg: 1.0
  max_translation: 0.02
  min_points: 50
