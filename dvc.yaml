stages:
  generate:
    foreach: [drag, fold, drop]
    do:
      cmd: python stages/generate.py --tier ${item}
      deps:
        - stages/generate.py
        - trtm_bench/__init__.py
        - trtm_bench/cloth
        - trtm_bench/config.py
        - trtm_bench/data
        - trtm_bench/errors.py
        - trtm_bench/gap
        - trtm_bench/io.py
        - trtm_bench/render
      params:
        - base
        - profiles
        - generate
      outs:
        # persist: a killed run keeps its finished shards and a rerun makes only the missing ones
        - data/synthetic/${item}:
            persist: true
  look:
    # a few samples as a PNG grid; the cloths' shape statistics beside the authors' Blender samples
    cmd: python stages/look.py
    deps:
      - stages/look.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval/__init__.py
      - trtm_bench/eval/silhouette.py
      - trtm_bench/io.py
      - trtm_bench/manip/__init__.py
      - trtm_bench/manip/metrics.py
      - trtm_bench/render
      - trtm_bench/report/__init__.py
      - trtm_bench/report/dataset.py
      - data/synthetic/drag
      - data/synthetic/fold
      - data/synthetic/drop
    params:
      - evaluate.release
    outs:
      - reports/dataset_stats.md:
          cache: false
    metrics:
      - reports/dataset_stats.json:
          cache: false
    plots:
      - reports/dataset_samples.png:
          cache: false
  publish:
    # the generated set as a Hugging Face dataset folder (Parquet, card) with its Croissant description
    cmd: python stages/publish.py
    deps:
      - stages/publish.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/io.py
      - trtm_bench/render
      - data/synthetic/drag
      - data/synthetic/fold
      - data/synthetic/drop
    params:
      - publish
    outs:
      - data/published
  calibration:
    # the cloths' statistics and an energy test against each half of the authors' Blender samples
    cmd: python stages/calibration.py
    deps:
      - stages/calibration.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval
      - trtm_bench/gap
      - trtm_bench/io.py
      - trtm_bench/manip
      - trtm_bench/model
      - trtm_bench/render
      - trtm_bench/report
      - data/synthetic/drag
      - data/synthetic/fold
      - data/synthetic/drop
    params:
      - evaluate.release
      - calibration
    outs:
      - data/calibration
      - reports/calibration/calibration.md:
          cache: false
    metrics:
      - reports/calibration/calibration.json:
          cache: false
    plots:
      - reports/calibration/calibration_hist.png:
          cache: false
      - reports/calibration/calibration_strain_turn.png:
          cache: false
  train:
    cmd: python stages/train.py
    deps:
      - stages/train.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/io.py
      - trtm_bench/model
      - trtm_bench/render
      - data/synthetic/drag
      - data/synthetic/fold
      - data/synthetic/drop
    params:
      - base
      - profiles
      - train
    outs:
      # persist: a killed run resumes from its last epoch
      - data/models/reconstruction:
          persist: true
    metrics:
      - reports/train_metrics.json:
          cache: false
    plots:
      - reports/train_history.csv:
          cache: false
          x: epoch
          y: val_vertex_l1
  import_real:
    # keypoint labels of the release's real images: person-checked files where they exist,
    # otherwise proposals from the cloth's coloured markers (params import_real.release)
    cmd: python stages/import_real.py
    deps:
      - stages/import_real.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/io.py
      - trtm_bench/render
    params:
      - import_real
    outs:
      - data/real
    metrics:
      - reports/import_real.json:
          cache: false
  evaluate:
    # Table 1: the synthetic-trained model on our test split, the Blender samples and the real images
    foreach: ${evaluate.variants}
    do:
      cmd: python stages/evaluate.py --variant ${key}
      deps:
        - stages/evaluate.py
        - trtm_bench/__init__.py
        - trtm_bench/cloth
        - trtm_bench/config.py
        - trtm_bench/data
        - trtm_bench/errors.py
        - trtm_bench/eval
        - trtm_bench/io.py
        - trtm_bench/model
        - trtm_bench/render
        - ${train.checkpoint}
        - data/synthetic/drag
        - data/synthetic/fold
        - data/synthetic/drop
        - data/real
      params:
        - base
        - profiles
        - train.checkpoint
        - evaluate
      outs:
        - data/eval/${key}.json
  ablation:
    # Table 2: each variant prepared (retrained, fine-tuned, or the reference) and evaluated
    foreach: [no_attention, no_train_aug, no_test_aug, tune_training, tune_optimising]
    do:
      cmd: python stages/ablation.py ${item}
      deps:
        - stages/ablation.py
        - trtm_bench/__init__.py
        - trtm_bench/cloth
        - trtm_bench/config.py
        - trtm_bench/data
        - trtm_bench/errors.py
        - trtm_bench/eval
        - trtm_bench/io.py
        - trtm_bench/model
        - trtm_bench/render
        - data/models/reconstruction
        - data/synthetic/drag
        - data/synthetic/fold
        - data/synthetic/drop
        - data/real
      params:
        - base
        - profiles
        - train
        - evaluate
        - ablation
      outs:
        - data/models/ablation/${item}:
            persist: true
        - data/eval/${item}.json
  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval
      - trtm_bench/io.py
      - trtm_bench/model
      - trtm_bench/render
      - trtm_bench/report/__init__.py
      - trtm_bench/report/tables.py
      - data/eval/synthetic_trained.json
      - data/eval/no_attention.json
      - data/eval/no_train_aug.json
      - data/eval/no_test_aug.json
      - data/eval/tune_training.json
      - data/eval/tune_optimising.json
    params:
      - base
      - report
    outs:
      - reports/table1.md:
          cache: false
      - reports/table1.csv:
          cache: false
      - reports/table1.tex:
          cache: false
      - reports/table2.md:
          cache: false
      - reports/table2.csv:
          cache: false
      - reports/table2.tex:
          cache: false
  robot_check:
    # the trials' gripper programmes through the dual-arm model: reach, joint limits, collisions
    cmd: trtm-bench robot check --trials ${robot.check_trials} --seed ${robot.seed} --json reports/robot_check.json --summary reports/robot_check_summary.json
    deps:
      - trtm_bench/__init__.py
      - trtm_bench/cli.py
      - trtm_bench/cloth
      - trtm_bench/errors.py
      - trtm_bench/io.py
      - trtm_bench/robot
    params:
      - robot
    outs:
      - reports/robot_check.json:
          cache: false
    metrics:
      - reports/robot_check_summary.json:
          cache: false
  querying:
    # per target, the dual-arm flip of the canonical cloth through every pair of groups, ranked
    cmd: python stages/querying.py
    deps:
      - stages/querying.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval/__init__.py
      - trtm_bench/eval/bootstrap.py
      - trtm_bench/eval/silhouette.py
      - trtm_bench/io.py
      - trtm_bench/log
      - trtm_bench/manip
      - trtm_bench/model
      - trtm_bench/render
      - trtm_bench/robot
    params:
      - base
      - manip
    outs:
      - data/manip/querying.json
  trials:
    # dual-arm (Simu-GT, Simu-RE, value network, random) and single-arm (ours, VCD-style) trials,
    # each an episode in data/trials (.mcap + .rrd)
    cmd: python stages/trials.py
    deps:
      - stages/trials.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval/__init__.py
      - trtm_bench/eval/bootstrap.py
      - trtm_bench/eval/silhouette.py
      - trtm_bench/io.py
      - trtm_bench/log
      - trtm_bench/manip
      - trtm_bench/model
      - trtm_bench/render
      - trtm_bench/robot
      - trtm_bench/sources.py
      - data/manip/querying.json
      - data/models/reconstruction
    params:
      - base
      - train.checkpoint
      - manip
    outs:
      - data/trials:
          persist: true
      - data/manip/baselines:
          persist: true
  fig5:
    cmd: python stages/fig5.py
    deps:
      - stages/fig5.py
      - trtm_bench/__init__.py
      - trtm_bench/errors.py
      - trtm_bench/io.py
      - trtm_bench/manip/__init__.py
      - trtm_bench/manip/fig5.py
      - trtm_bench/report/__init__.py
      - trtm_bench/report/fig5.py
      - data/trials
    metrics:
      - reports/manip_metrics.json:
          cache: false
    plots:
      - reports/fig5.png:
          cache: false
      - reports/fig5.csv:
          cache: false
  gap:
    # where the simulation disagrees with measured images, which named cause explains it, the fitted
    # extension (cloth_params.yaml for generate.cloth_params; extension.yaml for the sensor)
    cmd: python stages/gap.py
    deps:
      - stages/gap.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval/__init__.py
      - trtm_bench/eval/bootstrap.py
      - trtm_bench/gap
      - trtm_bench/io.py
      - trtm_bench/render
    params:
      - base
      - gap
    outs:
      - data/gap/real
      - reports/gap/gap.md:
          cache: false
      - reports/gap/cloth_params.yaml:
          cache: false
      - reports/gap/extension.yaml:
          cache: false
    metrics:
      - reports/gap/gap.json:
          cache: false
    plots:
      - reports/gap/gap_statistics.png:
          cache: false
      - reports/gap/gap_examples.png:
          cache: false
      - reports/gap/gap_ranking.png:
          cache: false
  gap_downstream:
    # does a reconstruction model trained on the extended simulation explain the measured images better?
    cmd: python stages/gap_downstream.py
    deps:
      - stages/gap_downstream.py
      - trtm_bench/__init__.py
      - trtm_bench/cloth
      - trtm_bench/config.py
      - trtm_bench/data
      - trtm_bench/errors.py
      - trtm_bench/eval
      - trtm_bench/gap
      - trtm_bench/io.py
      - trtm_bench/model
      - trtm_bench/render
      - reports/gap/extension.yaml
      - data/models/reconstruction
    params:
      - base
      - profiles
      - train
      - generate.image_size
      - evaluate.release
      - gap.out
      - gap.downstream
    outs:
      # persist: a rerun reuses verified shards and resumes the fine-tuning
      - data/gap/downstream:
          persist: true
      - reports/gap/downstream.md:
          cache: false
    metrics:
      - reports/gap/downstream.json:
          cache: false
