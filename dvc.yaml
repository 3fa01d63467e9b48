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
