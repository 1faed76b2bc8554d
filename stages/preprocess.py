"""Stage preprocess: decode and resize split frames into the memory-mappable training cache.

Besides the cache it writes a small uncached summary (reports/preprocess.json). That plain output
also keeps DVC from restoring this stage from its run cache instead of running it, so a killed
run's staging folder is always cleared by the next run."""

import sys
from pathlib import Path

from uwdepth.atomic import stage_outputs
from uwdepth.config import load_params
from uwdepth.data import cache, layout
from uwdepth.errors import run_cli

CACHE, SUMMARY = Path("data/cache"), Path("reports/preprocess.json")


def main(argv=None):
    params = load_params()
    layout.set_max_pixels(params.data.max_pixels)
    _, scenes = layout.load_dataset("data/raw")
    splits = layout.read_splits("data/splits")
    with stage_outputs() as out:
        manifest = cache.build_cache(scenes, splits, out.dir(CACHE), params.preprocess.width, params.preprocess.height,
                                     homomorphic=params.augment.homomorphic, seed=params.data.synthetic.seed)
        counts = {k: len(v["ids"]) for k, v in manifest["splits"].items()}
        out.write_json(SUMMARY, {"size": [params.preprocess.width, params.preprocess.height], "frames": counts,
                                 "homomorphic_variants": params.augment.homomorphic.variants,
                                 "files": manifest["files"]})
    print(f"preprocess: cached {counts} at {params.preprocess.width}x{params.preprocess.height}")


if __name__ == "__main__":
    sys.exit(run_cli(main))
