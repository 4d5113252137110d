# ARKitScenes (dataset-formats.md §5). layout raw: <root>/<Training|Validation|Test>/<video_id>/{lowres_wide/*.png,
# lowres_depth/*.png (uint16 mm), lowres_wide_intrinsics/*.pincam, lowres_wide.traj (world-to-camera)} and
# <root>/metadata.csv (video_id, sky_direction: frames are turned upright). layout preprocessed (CUT3R):
# <split>/<video_id>/{vga_wide/*.jpg, lowres_depth/*.png, scene_metadata.npz (c2w, [w,h,fx,fy,cx,cy])}.
name: arkitscenes
root: null
layout: raw                     # raw | preprocessed
splits: null
pose_sync: interpolate          # interpolate (slerp/lerp the 10 Hz .traj at each frame's time) | nearest
pose_tolerance_frames: 0.5      # nearest: keep frames within this many frame periods of a pose
max_pose_gap_s: 0.5             # interpolate: frames inside a longer .traj gap are dropped (counted)
sky_from: poses                 # poses (gravity in the z-up world) | metadata (metadata.csv sky_direction)
default_sky: null               # sky_direction where neither decides (Up|Down|Left|Right); null = fail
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
