# One knob chooses the scale of the whole pipeline; each stage reads its own section plus `base`.
base:
  profile: smoke        # smoke: a minute on a laptop | cpu: an evening on 2 cores | paper: 120k, GPU
  seed: 0

profiles:
  smoke: {count: 12, shard_size: 12, batch: 12}
  cpu: {count: 2000, shard_size: 250, batch: 32}
  paper: {count: 40000, shard_size: 500, batch: 128}

generate:
  template: template_square
  cloth_params: null    # null: the registered defaults; or a YAML file of ClothParams fields
  device: cpu
  image_size: 224       # registered top-view images (the authors' network input size)
