# One knob chooses the scale of the whole pipeline; each stage reads its own section plus `base`.
base:
  profile: smoke        # smoke: ~8 min on 2 cores from a fresh clone | cpu: an evening on 2 cores | paper: 120k, GPU
  seed: 0

profiles:
  # count/shard_size/batch: samples per tier (batch: cloths simulated together; the bytes do not depend
  # on it, and one batch a shard keeps the kernel's lanes busiest); model/epochs/train_batch: the GNN
  # (lr/lr_decay_every, where given, override the train section's); eval_limit: samples per evaluated source (null: all);
  # tune_steps/tune_epochs: tuning by optimising / by training (Table 2)
  smoke: {count: 30, shard_size: 15, batch: 15, model: tiny, epochs: 2, train_batch: 8, eval_limit: 4,
          tune_steps: 2, tune_epochs: 1}
  # cpu: 14 epochs of 5.4k training samples fit the 2 h training budget of 2 cores (11.6 samples/s, bench model);
  # a short schedule wants a larger step than the authors' 200-epoch one, decayed x0.1 after 10 epochs
  cpu: {count: 2000, shard_size: 250, batch: 250, model: cpu, epochs: 14, train_batch: 32, lr: 1.0e-3,
        lr_decay_every: 10, eval_limit: null, tune_steps: 100, tune_epochs: 10}
  paper: {count: 40000, shard_size: 500, batch: 500, model: paper, epochs: 200, train_batch: 32,
          eval_limit: null, tune_steps: 100, tune_epochs: 10}

generate:
  template: template_square
  cloth_params: null    # or a YAML file of ClothParams fields (then cloth_model: null)
  cloth_model: blender_crease  # a named cloth model (cloth/params.py CLOTH_MODELS): blender_crease (calibrated towards
                               # the authors' Blender samples, edges short where the cloth folds) | blender_fit (the
                               # same without the crease) | symmetric (the model before); null with cloth_params/extension
  tier_ranges: blender_fit  # named action ranges (cloth/tiers.py TIER_RANGES): blender_fit | paper (the ranges before)
  extension: null       # or an extension.yaml of the gap stage (cloth + gripper slip + sensor calibration),
                        # e.g. reports/gap/extension.yaml; not together with cloth_params
  device: cpu
  image_size: 224       # registered top-view images (the authors' network input size)

publish:
  # trtm-bench publish data/synthetic data/published: Parquet files of at most rows_per_file samples, in row
  # groups of rows_per_group (what a streaming reader holds at a time: 100 samples are ~13 MB at 224 px)
  rows_per_file: 2000
  rows_per_group: 100

train:
  lr: 1.0e-4
  lr_decay_every: 100
  keypoint_weight: 0.1   # L1(vertices) + 0.1 L1(keypoints), the authors' released loss
  augment: true
  noise: two_scale       # the authors' training noise on cloth pixels (render/sensor.py); null for none
  # the best model of the train stage (best.pt in its run folder, the folder dvc.yaml names as its out), which
  # evaluate, ablation, gap_downstream and the trials read
  checkpoint: data/models/reconstruction/best.pt

import_real:
  release: ../shared/trtm_release   # the authors' release layout; a missing folder is reported, not fatal
  split: test
  cloths: [template_square, smaller_square, larger_square, rectangle, shirt]
  checked_labels: labels/real       # person-checked COCO <cloth>.json, used instead of marker proposals

evaluate:
  synthetic: data/synthetic
  synthetic_split: test
  release: ../shared/trtm_release
  release_split: test
  labels: data/real                 # import_real's folders (one labels.json per cloth)
  image_size: null                  # null: native size (552 px Blender, 720 px real)
  batch: 8
  limit: null
  variants:
    # each evaluates train.checkpoint; test_aug: the 8-rotation test-time selection
    synthetic_trained: {test_aug: true}

calibration:
  # the generated set beside the authors' Blender samples (evaluate.release), on seeded halves of them
  split: test
  seed: 0
  n_perm: 2000                      # permutations of the energy test

ablation:
  tune_image_size: 64               # silhouette resolution of the label-free tuning losses

report:
  table1_variant: synthetic_trained

robot:
  check_trials: 20
  seed: 0

manip:
  template: template_square
  tolerance: 0.03                  # querying levels: pairs within this similarity of the best share a level
  fling: {swing_speed: 0.6}        # m/s; faster swings break the lay-down of a flat cloth
  noise: two_scale                 # sensor noise on the observation of Simu-RE
  test_rotations: 8
  counts: {smoke: 1, cpu: 20, paper: 500}      # crumpled cloths per tier and target
  tiers: {smoke: [drag]}                       # the tiers crumpled, where not all three (smoke: every method and
                                               # target on one dragged cloth)
  # the groups the querying lists pair, where not all 25 (smoke: the corners, edge midpoints and centre, 36 pairs
  # instead of 300; the first levels of every target are among them)
  querying_groups: {smoke: [0, 2, 4, 10, 12, 14, 20, 22, 24]}
  # the trials' cloth (crumpling and manipulation): still the model before the calibration, as are the querying
  # list and the baselines it is compared with; blender_fit / blender_fit run the trials on the calibrated cloth
  # (blender_crease, generate's default, is worse to flatten by flinging: docs/results.md, Manipulation)
  cloth_model: symmetric
  tier_ranges: paper
  # the rollout extension of ours (policy "rollout"): the list's first `candidates` pairs flipped in the
  # simulator from the mesh in hand (Simu-GT and Simu-RE), each with the trials' fling and with every
  # fling of `variants` (overrides of `fling`), the best outcome the robot carries out cleanly taken;
  # partial_levels: the list's first levels also tried where their groups are only partly visible
  # (pinched at a visible member); tip_levels: the list's first levels also tried pinched at the groups'
  # tips (a corner group at its corner); targets: where it runs
  rollout: {candidates: 8, variants: [{forward: 0.10}, {stretch: 1.0}, {backward: 0.25}], partial_levels: 1,
            tip_levels: 1, targets: [triangle, rectangle]}
  # the profiles' overrides of `rollout` (smoke: two pairs and the trials' fling only, every branch still run)
  rollout_profiles: {smoke: {candidates: 2, variants: [], partial_levels: 0, tip_levels: 0}}
  baselines:
    smoke: {value_net_samples: 16, value_net_epochs: 5, vcd_samples: 16, vcd_epochs: 5, vcd_shots: 16}
    cpu: {value_net_samples: 256, value_net_epochs: 40, vcd_samples: 128, vcd_epochs: 25, vcd_shots: 100}
    paper: {value_net_samples: 20000, value_net_epochs: 60, vcd_samples: 5000, vcd_epochs: 40, vcd_shots: 500}

gap:
  release: ../shared/trtm_release   # the measured images: the release's real depth images of one cloth
  cloth: template_square
  measured: data/gap/real           # the measured folder written from the release
  measured_dir: null                # or a measured folder of your own (docs/measured_format.md)
  out: reports/gap
  causes: null                      # null: every named cause (trtm_bench/gap/causes.py)
  alpha: 0.05                       # family-wise error over the causes tested in a round
  # grid values per simulated cause and simulated cloths compared with the measured distribution
  # (smoke: fewer of both, every cause still fitted)
  grid_n: {smoke: 3, cpu: 5, paper: 5}
  n_sim: {smoke: 6, cpu: 12, paper: 12}
  image_px: 180
  device: cpu
  # the fitted extension's gain downstream: the reference model fine-tuned on `counts` samples per tier
  # of the original and of the extended simulator for `epochs`, scored on the measured images
  downstream:
    counts: {smoke: 4, cpu: 200, paper: 2000}
    epochs: {smoke: 1, cpu: 3, paper: 5}
    sources: [T_real]
