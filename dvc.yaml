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
