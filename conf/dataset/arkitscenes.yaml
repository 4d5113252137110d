# ARKitScenes (dataset-formats.md §5). layout raw: <root>/<Training|Validation|Test>/<video_id>/{lowres_wide/*.png,
# lowres_depth/*.png (uint16 mm), lowres_wide_intrinsics/*.pincam, lowres_wide.traj (world-to-camera)} and
# <root>/metadata.csv (video_id, sky_direction: frames are turned upright). layout preprocessed (CUT3R):
# <split>/<video_id>/{vga_wide/*.jpg, lowres_depth/*.png, scene_metadata.npz (c2w, [w,h,fx,fy,cx,cy])}.
name: arkitscenes
root: null
layout: raw                     # raw | preprocessed
splits: null
max_time_offset_s: 0.05         # a frame takes the nearest .traj sample within this, else it is dropped (counted)
default_sky: null               # sky_direction for videos missing from metadata.csv (Up|Down|Left|Right); null = fail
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
