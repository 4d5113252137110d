# Foxglove-schema MCAP recordings: <root>/*.mcap or <root>/<split>/*.mcap (or root = one .mcap file).
# Protobuf or JSON encoded (see pipeline/sources/mcap.py; ROS 2 bags stored as MCAP: dataset=rosbag).
# No built-in sample: root is required.
name: mcap
root: null
splits: null
default_split: train
topics:
  image: /camera/image           # foxglove.CompressedImage or foxglove.RawImage
  calibration: /camera/calibration   # foxglove.CameraCalibration (required)
  pose: /tf                      # foxglove.FrameTransform(s) (a transform tree), or foxglove.PoseInFrame (required)
  static_pose: /tf_static        # FrameTransform(s) that hold at all times (absent: none)
  depth: null                    # optional: RawImage 16UC1/32FC1 or 16-bit PNG
world_frame: null                # null = the root of the camera's transform tree
camera_frame: null               # null = the images' frame_id
camera_axes: optical             # Foxglove camera frames are optical (x right, y down, z forward)
sync_tolerance_ms: 20.0          # transform interpolation and depth matching by timestamp
depth_scale: 0.001               # 16-bit depth units -> metres (millimetres)
undistort: false                 # true: plumb_bob / rational_polynomial / equidistant undone with OpenCV
chunk_windows: 1                 # windows per job scene (time chunk); null = a whole file is one scene
window_length: 48
window_stride: null
frame_stride: 1
min_window_frames: 12
min_valid_points: 0            # recordings carry no tracks: the filters below and the alignment thresholds
                               # do not apply (the window code still records them in each sample's meta)
min_track_length: 1
min_motion: 0.0
motion_threshold: 0.01
max_tracks: null
max_reprojection_px: 2.0
density_level: window
alignment:
  mode: pose                     # the recorded poses are used as they are
  max_rms_residual: 0.02         # the thresholds apply with mode check | fit (frame-0 tracks fitted onto depth)
  max_rotation_deg: 1.0
  max_translation: 0.02
  min_points: 50
