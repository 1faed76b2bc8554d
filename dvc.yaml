# Training checkpoints (data/checkpoints/<stage>/) are a working folder, not a DVC output: a
# re-run of a killed stage resumes from them, and experiments in temporary copies do not
# retrain ablations whose inputs did not change.
stages:
  download_split:
    cmd: python stages/download_split.py
    deps:
      - stages/download_split.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/stats.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/download.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/motion.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/data/sources.py
      - src/uwdepth/data/summary.py
      - src/uwdepth/data/synthetic.py
    params:
      - data
      - eval.test_frames
      - train.frame_ids
      - preprocess.width
      - preprocess.height
    outs:
      - data/raw:
          cache: false
      - data/splits
      - reports/data.json:
          cache: false

  preprocess:
    cmd: python stages/preprocess.py
    deps:
      - stages/preprocess.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - data/raw
      - data/splits
    params:
      - preprocess
      - augment.homomorphic
      - data.synthetic.seed
    outs:
      - data/cache
      - reports/preprocess.json:    # uncached: DVC then runs the stage rather than restoring it
          cache: false

  pretrain:
    cmd: python stages/pretrain.py
    deps:
      - stages/pretrain.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/codebase.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/memory.py
      - src/uwdepth/device.py
      - src/uwdepth/gpus.py
      - src/uwdepth/visualize.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/data/prefetch.py
      - src/uwdepth/evaluation/__init__.py
      - src/uwdepth/evaluation/metrics.py
      - src/uwdepth/method
      - src/uwdepth/models
      - data/cache
      - starts                      # the fixed start (make start) that train.init_from names, committed
    params:                         # exactly what the starts read: not the rows' train.steps, lr_step, seeds, workers, threads
      - pretrain
      - model
      - train.frame_ids             # the underwater phase's (the in-air phase's: pretrain.frame_ids)
      - train.batch_size
      - train.lr
      - train.lr_gamma
      - train.log_every
      - train.device
      - train.precision
      - train.init_from
      - train.validate
      - hardware.nproc_per_node     # the ranks train each start together (rank-split batches); where the
      - hardware.nnodes             # rendezvous is and gpu_locks change nothing trained, so they are not listed
      - loss.automask
      - augment.color_jitter
      - augment.flip
      - preprocess.reference_width
    outs:
      - data/models/pretrain
      - reports/train/pretrain:
          cache: false
      - reports/train/pretrain.json:
          cache: false

  # Before DVC deletes any row's outputs, whose paths hold the row's name (stages/check_rows.py).
  check_rows:
    cmd: python stages/check_rows.py
    deps:
      - stages/check_rows.py
      - src/uwdepth/atomic.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/textfiles.py
    params:
      - ablations
    outs:
      - data/rows-checked:
          cache: false

  train:
    foreach: ${ablations}
    do:
      cmd: python stages/train.py         # the row comes from DVC_STAGE (train@<row>), never the shell
      deps:
        - stages/train.py
        - src/uwdepth/atomic.py
        - src/uwdepth/data/image_size.py
        - src/uwdepth/textfiles.py
        - src/uwdepth/checksum.py
        - src/uwdepth/codebase.py
        - src/uwdepth/composition.py
        - src/uwdepth/config.py
        - src/uwdepth/comparisons.py
        - src/uwdepth/memory.py
        - src/uwdepth/device.py
        - src/uwdepth/gpus.py
        - src/uwdepth/visualize.py
        - src/uwdepth/data/__init__.py
        - src/uwdepth/data/augment.py
        - src/uwdepth/data/cache.py
        - src/uwdepth/data/layout.py
        - src/uwdepth/data/physics.py
        - src/uwdepth/data/prefetch.py
        - src/uwdepth/evaluation/__init__.py
        - src/uwdepth/evaluation/metrics.py
        - src/uwdepth/method
        - src/uwdepth/models
        - data/cache
        - data/models/pretrain
        - data/rows-checked
      params:
        - model
        - train
        - loss
        - augment
        - ablations.${key}
        - preprocess.reference_width
        - hardware.nproc_per_node   # as pretrain's
        - hardware.nnodes
      outs:                         # persist: DVC never deletes a path named after a row; the stage checks
        - data/models/${key}:       # the name first and replaces its outputs whole (src/uwdepth/atomic.py)
            persist: true
        - reports/train/${key}.json:
            cache: false
            persist: true
        - reports/train/${key}:     # DVCLive curves and previews; `dvc plots show` overlays them (plots: below)
            cache: false
            persist: true

  evaluate_priors:
    cmd: python stages/evaluate.py --priors
    deps:
      - stages/evaluate.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/device.py
      - src/uwdepth/gpus.py
      - src/uwdepth/stats.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/evaluation/__init__.py
      - src/uwdepth/evaluation/evaluate.py
      - src/uwdepth/evaluation/metrics.py
      - src/uwdepth/evaluation/priors.py
      - src/uwdepth/models
      - data/cache
      - data/raw
      - data/splits
    params:
      - eval
    outs:
      - data/eval/priors
      - reports/eval/priors.json:
          cache: false

  evaluate_start:
    cmd: python stages/evaluate.py --start
    deps:
      - stages/evaluate.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/device.py
      - src/uwdepth/gpus.py
      - src/uwdepth/stats.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/evaluation/__init__.py
      - src/uwdepth/evaluation/evaluate.py
      - src/uwdepth/evaluation/metrics.py
      - src/uwdepth/evaluation/priors.py
      - src/uwdepth/models
      - data/models/pretrain
      - data/cache
      - data/raw
      - data/splits
    params:
      - eval.test_frames        # eval but zero_shot, which only evaluate_priors reads
      - eval.min_depth
      - eval.max_depth
      - eval.bg_scenes
      - eval.batch_size
      - pretrain.seeds
      - train.device
    outs:
      - data/eval/start
      - reports/eval/start.json:
          cache: false

  evaluate:
    foreach: ${ablations}
    do:
      cmd: python stages/evaluate.py      # the row comes from DVC_STAGE (evaluate@<row>)
      deps:
        - stages/evaluate.py
        - src/uwdepth/atomic.py
        - src/uwdepth/data/image_size.py
        - src/uwdepth/textfiles.py
        - src/uwdepth/checksum.py
        - src/uwdepth/composition.py
        - src/uwdepth/config.py
        - src/uwdepth/comparisons.py
        - src/uwdepth/device.py
        - src/uwdepth/gpus.py
        - src/uwdepth/stats.py
        - src/uwdepth/data/__init__.py
        - src/uwdepth/data/augment.py
        - src/uwdepth/data/cache.py
        - src/uwdepth/data/layout.py
        - src/uwdepth/data/physics.py
        - src/uwdepth/evaluation/__init__.py
        - src/uwdepth/evaluation/evaluate.py
        - src/uwdepth/evaluation/metrics.py
        - src/uwdepth/evaluation/priors.py
        - src/uwdepth/models
        - data/models/${key}
        - data/cache
        - data/raw
        - data/splits
      params:
        - eval.test_frames        # eval but zero_shot, which only evaluate_priors reads
        - eval.min_depth
        - eval.max_depth
        - eval.bg_scenes
        - eval.batch_size
        - train.seeds
        - train.device
      outs:                         # persist: as train's
        - data/eval/${key}:
            persist: true
        - reports/eval/${key}.json:
            cache: false
            persist: true

  train_uwnet:
    cmd: python stages/train_uwnet.py
    deps:
      - stages/train_uwnet.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/codebase.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/memory.py
      - src/uwdepth/device.py
      - src/uwdepth/gpus.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/data/rgbd.py
      - src/uwdepth/method/__init__.py
      - src/uwdepth/method/domain_transfer.py
      - src/uwdepth/method/loop.py
      - src/uwdepth/models
      - data/cache
      - data/raw
    params:
      - uwnet
      - data.train_only_scenes
      - train.seeds
      - train.device
    outs:
      - data/models/uwnet
      - reports/train/uwnet.json:
          cache: false

  evaluate_uwnet:
    cmd: python stages/evaluate_uwnet.py
    deps:
      - stages/evaluate_uwnet.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/codebase.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/memory.py
      - src/uwdepth/device.py
      - src/uwdepth/gpus.py
      - src/uwdepth/stats.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/evaluation/__init__.py
      - src/uwdepth/evaluation/evaluate.py
      - src/uwdepth/evaluation/metrics.py
      - src/uwdepth/evaluation/priors.py
      - src/uwdepth/method/__init__.py
      - src/uwdepth/method/domain_transfer.py
      - src/uwdepth/method/loop.py
      - src/uwdepth/models
      - data/models/uwnet
      - data/cache
      - data/raw
      - data/splits
    params:
      - eval.test_frames        # eval but zero_shot, which only evaluate_priors reads
      - eval.min_depth
      - eval.max_depth
      - eval.bg_scenes
      - eval.batch_size
      - uwnet.enabled
      - train.device
    outs:
      - data/eval/uwnet
      - reports/eval/uwnet.json:
          cache: false

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - src/uwdepth/atomic.py
      - src/uwdepth/data/image_size.py
      - src/uwdepth/textfiles.py
      - src/uwdepth/checksum.py
      - src/uwdepth/composition.py
      - src/uwdepth/config.py
      - src/uwdepth/comparisons.py
      - src/uwdepth/paper.py
      - src/uwdepth/stats.py
      - src/uwdepth/data/__init__.py
      - src/uwdepth/data/augment.py
      - src/uwdepth/data/cache.py
      - src/uwdepth/data/layout.py
      - src/uwdepth/data/physics.py
      - src/uwdepth/evaluation/__init__.py
      - src/uwdepth/evaluation/claims.py
      - src/uwdepth/evaluation/evaluate.py
      - src/uwdepth/evaluation/frame_gap.py
      - src/uwdepth/evaluation/figures.py
      - src/uwdepth/evaluation/learning_curve.py
      - src/uwdepth/evaluation/metrics.py
      - src/uwdepth/evaluation/power.py
      - src/uwdepth/evaluation/priors.py
      - src/uwdepth/evaluation/report.py
      - src/uwdepth/machine.py
      - src/uwdepth/method/__init__.py
      - src/uwdepth/method/geometry.py
      - src/uwdepth/method/losses.py
      - src/uwdepth/method/ssim.py
      - src/uwdepth/models
      - reports/eval
      - data/eval
      - reports/train
      - data/cache
      - data/raw
      - reports/pilot               # the learning-curve pilot (make pilot): its curve and the steps it chose
    params:
      - data.folder.holdout
      - ablations
      - report
      - eval.bg_scenes
      - train.seeds
      - pretrain                    # the starts' curves, and the setting the pilot's choice holds for
      - pilot.row
      - train.frame_ids
      - train.lr_step
      - train.steps                 # against the pilot's choice, for this setting (below)
      - train.lr
      - train.batch_size
      - model
      - data.source
      - preprocess.width
      - preprocess.height
      - loss.alpha
      - loss.lvw
      - loss.corr.enabled
      - augment.homomorphic
      - preprocess.reference_width
    outs:
      - reports/results.md:         # every number of the run, with its commit, machine and data
          cache: false
      - reports/run.json:           # which run it is (commit, machine, data): strings, so no metric
          cache: false
      - reports/ablation.md:
          cache: false
      - reports/ablation.csv:
          cache: false
      - reports/claims.json:
          cache: false
      - reports/figures:
          cache: false
      - reports/curves:             # every run's curves in one table per term, for the overlays below
          cache: false
    metrics:                        # one file per row (rows/) and per claim (claims/): one line each
      - reports/metrics:
          cache: false

# `dvc plots show`: one overlay per training term (every row and seed, and each start's two
# phases; template in .dvc/plots/overlay.json) and the report's figures.
plots:
  - total loss:
      template: overlay
      x: step
      y:
        reports/curves/loss.tsv: loss
  - reprojection term:
      template: overlay
      x: step
      y:
        reports/curves/reprojection.tsv: reprojection
  - smoothness term:
      template: overlay
      x: step
      y:
        reports/curves/smoothness.tsv: smoothness
  - validation AbsRel:              # every checkpoint, on the val split at the training size
      template: overlay
      x: step
      y:
        reports/curves/val_abs_rel.tsv: abs_rel
  - validation loss (each row's own):
      template: overlay
      x: step
      y:
        reports/curves/val_loss.tsv: loss
  - reports/figures
