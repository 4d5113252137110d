# MCAP recordings (robots, phones): <root>/*.mcap or <root>/<split>/*.mcap (or root = one .mcap file).
# Foxglove schemas, protobuf or JSON encoded (see pipeline/sources/mcap.py). No built-in sample: root is required.
name: mcap
root: null
splits: null
default_split: train
topics:
  image: /camera/image           # foxglove.CompressedImage or foxglove.RawImage
  calibration: /camera/calibration   # foxglove.CameraCalibration (required)
  pose: /tf                      # foxglove.FrameTransform(s) world -> camera, or foxglove.PoseInFrame (required)
  depth: null                    # optional: RawImage 16UC1/32FC1 or 16-bit PNG
world_frame: world
camera_frame: null               # null = the images' frame_id
sync_tolerance_ms: 20.0          # image <-> pose / depth matching by message timestamp
depth_scale: 0.001               # 16-bit depth units -> metres (millimetres)
window_length: 48
window_stride: null
frame_stride: 1
min_window_frames: 12
min_valid_points: 0            # recordings carry no tracks: the density and motion filters do not apply
alignment:
  mode: pose                     # the recorded poses are used as they are
