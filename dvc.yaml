# Training checkpoints (data/checkpoints/<stage>/) are a working folder, not a DVC output: a
# re-run of a killed stage resumes from them, and experiments in temporary copies do not
# retrain ablations whose inputs did not change.
stages:
  download_split:
    cmd: python stages/download_split.py
    deps:
      - stages/download_split.py
      - src/uwdepth/synthetic.py
      - src/uwdepth/physics.py
      - src/uwdepth/sources.py
      - src/uwdepth/data.py
    params:
      - data
      - eval.test_frames
      - train.frame_ids
      - preprocess.width
    outs:
      - data/raw:
          cache: false
      - data/splits
    metrics:
      - reports/data.json:
          cache: false

  preprocess:
    cmd: python stages/preprocess.py
    deps:
      - stages/preprocess.py
      - src/uwdepth/cache.py
      - src/uwdepth/augment.py
      - src/uwdepth/physics.py
      - src/uwdepth/data.py
      - data/raw
      - data/splits
    params:
      - preprocess
      - augment.homomorphic
      - data.synthetic.seed
    outs:
      - data/cache

  pretrain:
    cmd: python stages/pretrain.py
    deps:
      - stages/pretrain.py
      - src/uwdepth/train.py
      - src/uwdepth/losses.py
      - src/uwdepth/geometry.py
      - src/uwdepth/models
      - data/cache
    params:
      - pretrain
      - model
      - train
      - loss.smoothness
      - loss.automask
      - augment.color_jitter
      - augment.flip
    outs:
      - data/models/pretrain
      - reports/train/pretrain:
          cache: false
      - reports/train/pretrain.json:
          cache: false

  train:
    foreach: ${ablations}
    do:
      cmd: python stages/train.py --ablation ${key}
      deps:
        - stages/train.py
        - src/uwdepth/train.py
        - src/uwdepth/runs.py
        - src/uwdepth/losses.py
        - src/uwdepth/geometry.py
        - src/uwdepth/augment.py
        - src/uwdepth/models
        - data/cache
        - data/models/pretrain
      params:
        - model
        - train
        - loss
        - augment
        - ablations.${key}
      outs:
        - data/models/${key}
        - reports/train/${key}.json:
            cache: false
      plots:
        - reports/train/${key}:
            cache: false
            persist: true

  evaluate_priors:
    cmd: python stages/evaluate.py --priors
    deps:
      - stages/evaluate.py
      - src/uwdepth/evaluate.py
      - src/uwdepth/priors.py
      - src/uwdepth/metrics.py
      - src/uwdepth/data.py
      - data/cache
      - data/raw
      - data/splits
    params:
      - eval
    outs:
      - reports/eval/priors.json:
          cache: false

  evaluate:
    foreach: ${ablations}
    do:
      cmd: python stages/evaluate.py --ablation ${key}
      deps:
        - stages/evaluate.py
        - src/uwdepth/evaluate.py
        - src/uwdepth/metrics.py
        - src/uwdepth/data.py
        - src/uwdepth/checkpoint.py
        - src/uwdepth/models
        - data/models/${key}
        - data/cache
        - data/raw
      params:
        - eval
        - train.seeds
      outs:
        - data/eval/${key}
        - reports/eval/${key}.json:
            cache: false

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - src/uwdepth/report.py
      - src/uwdepth/analysis.py
      - reports/eval
      - data/eval
      - reports/train
      - data/cache
      - data/raw
    params:
      - ablations
      - report
      - eval.bg_scenes
      - train.seeds
      - loss.alpha
      - loss.lvw
      - augment.homomorphic
    outs:
      - reports/ablation.md:
          cache: false
      - reports/ablation.csv:
          cache: false
    metrics:
      - reports/metrics.json:
          cache: false
    plots:
      - reports/figures:
          cache: false
