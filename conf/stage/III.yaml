# Stage III (paper §4): depth and camera fine-tune on static + dynamic sets, 25 epochs x 8000 episodes.
name: III
datasets: {arkitscenes: 1.0, hypersim: 1.0, scannetpp: 1.0, vkitti2: 1.0, waymo: 1.0,
           kubric: 1.0, stereo4d: 1.0, pointodyssey: 1.0, dynamic_replica: 1.0}  # paper gives no weights
epochs: 25
episodes_per_epoch: 8000
freeze: [motion_encoder, base_head, motion_head]
init: previous
points0: pred              # P0 from the predicted depth: the scale loss acts on it
lr_max: 1.0e-4
lr_min: 1.0e-7
warmup_epochs: 0.5
weight_decay: 0.05
loss_ramp:                 # weights of `terms` rise linearly from 0 over the first `epochs` (0: off)
  epochs: 0.0
  terms: [entropy, pseudo, singular]
loss:
  lambda_geo: 5.0          # released losses_cam.py: 5 * (camera + scale)
  depth: 1.0               # paper L_geo = depth + camera + scale
  camera: 1.0
  scale: 1.0
