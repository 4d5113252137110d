# ROS 2 bags (MCAP or SQLite .db3: a folder with metadata.yaml, or a bare .mcap/.db3) and ROS 1 .bag
# files, read with rosbags: root = one recording or a folder of them ([<split>/]<recording>).
# See pipeline/sources/rosbag.py and recording.py. No built-in sample: root is required.
name: rosbag
root: null
splits: null
default_split: train
topics:
  image: null          # sensor_msgs/Image or CompressedImage; null = the bag's one colour image topic
  camera_info: null    # sensor_msgs/CameraInfo; null = the one beside the image topic
  depth: null          # Image 16UC1/32FC1 or compressedDepth; null = the bag's one depth topic; none = no depth
  pose: null           # PoseStamped / PoseWithCovarianceStamped / Odometry; null = the TF tree (/tf, /tf_static)
tf_topics: [/tf, /tf_static]
pose_frame: null       # the frame a pose topic gives the pose of (null: Odometry's child frame, else the camera frame)
world_frame: null      # null = the root of the camera's transform tree
camera_frame: null     # null = the images' frame_id
camera_axes: optical   # optical (REP 105, what sensor_msgs specifies) | body (REP 103 x forward, y left, z up)
sync_tolerance_ms: 20.0  # TF interpolation (both bracketing samples within it) and depth matching
depth_scale: 0.001     # 16-bit depth units -> metres (millimetres)
undistort: false       # true: plumb_bob / rational_polynomial / equidistant undone with OpenCV onto P
chunk_windows: 1       # windows per job scene (time chunk); null = a whole recording is one scene
window_length: 48
window_stride: null
frame_stride: 1
min_window_frames: 12
min_valid_points: 0    # recordings carry no tracks: the filters below and the alignment thresholds
                       # do not apply (the window code still records them in each sample's meta)
min_track_length: 1
min_motion: 0.0
motion_threshold: 0.01
max_tracks: null
max_reprojection_px: 2.0
density_level: window
alignment:
  mode: pose           # the recorded poses are used as they are
  max_rms_residual: 0.02         # the thresholds apply with mode check | fit (frame-0 tracks fitted onto depth)
  max_rotation_deg: 1.0
  max_translation: 0.02
  min_points: 50
