# Kubric MOVi-F as published on TFDS: <root> is the TFDS data dir (holding movi_f/<config>/<version>/),
# or movi_f/, movi_f/<config>/ or the version folder itself. Read without TensorFlow.
name: movi_f
root: null                      # required: there is no built-in TFDS sample
config: null                    # 128x128, 256x256 or 512x512; null = the only one present (name one when there are several)
version: null                   # null = the highest version present (1.0.0)
splits: null                    # [train], [validation] or null = both
alignment:                      # the same Procrustes checks as dataset=kubric
  max_rms_residual: 0.002
  max_rotation_deg: 0.5
  max_translation: 0.002
  max_bbox_error: 0.01
  min_alignment_points: 50
