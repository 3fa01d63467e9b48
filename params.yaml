# One knob chooses the scale of the whole pipeline; each stage reads its own section plus `base`.
base:
  profile: smoke        # smoke: a minute on a laptop | cpu: an evening on 2 cores | paper: 120k, GPU
  seed: 0

profiles:
  smoke: {count: 12, shard_size: 12, batch: 12, model: tiny, epochs: 2, train_batch: 8}
  cpu: {count: 2000, shard_size: 250, batch: 32, model: cpu, epochs: 30, train_batch: 32}
  paper: {count: 40000, shard_size: 500, batch: 128, model: paper, epochs: 200, train_batch: 32}

generate:
  template: template_square
  cloth_params: null    # null: the registered defaults; or a YAML file of ClothParams fields
  device: cpu
  image_size: 224       # registered top-view images (the authors' network input size)

train:
  lr: 1.0e-4
  lr_decay_every: 100
  keypoint_weight: 0.1   # L1(vertices) + 0.1 L1(keypoints), the authors' released loss
  augment: true
  noise: two_scale       # the authors' training noise on cloth pixels (render/sensor.py); null for none
