stages:
  generate:
    foreach: [drag, fold, drop]
    do:
      cmd: python stages/generate.py --tier ${item}
      deps:
        - stages/generate.py
        - trtm_bench/cloth
        - trtm_bench/render
        - trtm_bench/data
      params:
        - base
        - profiles
        - generate
      outs:
        # persist: a killed run keeps its finished shards and a rerun makes only the missing ones
        - data/synthetic/${item}:
            persist: true
  look:
    cmd: python stages/look.py
    deps:
      - stages/look.py
      - trtm_bench/report/dataset.py
      - data/synthetic/drag
      - data/synthetic/fold
      - data/synthetic/drop
    plots:
      - reports/dataset_samples.png:
          cache: false
  train:
    cmd: python stages/train.py
    deps:
      - stages/train.py
      - trtm_bench/model
      - trtm_bench/bench/model.py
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
