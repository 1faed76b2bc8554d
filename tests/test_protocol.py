"""No protocol choice reads the test split: the starts, the pilot's step count and keep: best choose
on the val split (or the training frames) only, so the test split stays the test."""

import re

from conftest import REPO
from test_train import _run
from test_validation import val_cache  # noqa: F401 - the fixture
from uwdepth import codebase
from uwdepth.data.cache import Cache
from uwdepth.evaluation.metrics import depth_metrics
from uwdepth.method.train import train

# What chooses something: the starts (pretrain), the rows' weights (train, keep: best), the pilot
# that fixes train.steps and seeds, the fixed start (make start) and the protocol choices (make choices).
CHOOSERS = ["stages/pretrain.py", "stages/train.py", "stages/pilot.py", "stages/choices.py", "stages/start.py"]
# A read of the test split: the cache's, the split files', or its ids; assigning to it (the splitter,
# layout.split_scenes) is not a read.
TEST_READ = re.compile(r"""(?:split|has|read_split)\([^)]*["']test["']|["']test["']\s*\](?!\s*\+?=)""")


def test_no_choosing_stage_can_reach_the_test_split():
    """Nothing a choosing stage imports (lazily too) names the test split."""
    found = []
    for script in CHOOSERS:
        entry = REPO / script
        for path in sorted(codebase.import_closure(entry) | {entry}):
            found += [f"{path.relative_to(REPO)}: {m}" for m in TEST_READ.findall(path.read_text())]
    assert found == []


def test_the_check_sees_a_reader_of_the_test_split():
    assert TEST_READ.findall('split = cache.split("test")') and TEST_READ.findall("frames = ids['test']")
    assert not TEST_READ.findall('cache.split("val")') and not TEST_READ.findall('split["test"] += ids[n:]')


class NoTest(Cache):
    """A cache whose test split cannot be read: any attempt fails the test."""

    def split(self, split):
        assert split != "test", "a choice read the test split"
        return super().split(split)

    def has(self, split):
        assert split != "test", "a choice asked for the test split"
        return super().has(split)


def test_keep_best_chooses_on_val_without_touching_the_test_split(val_cache, tmp_path):  # noqa: F811
    cache = NoTest(val_cache.root)
    summary = train(_run(steps=4, checkpoint_every=2, keep="best"), cache, tmp_path / "m", tmp_path / "ck",
                    progress=False, val_metrics=depth_metrics)
    assert summary["kept"]["step"] in (2, 4) and "abs_rel" in summary["val"]


def test_a_start_trains_in_air_without_touching_the_test_split(val_cache, tmp_path):  # noqa: F811
    """The starts' in-air phase (pretrain) reads the twin of the training frames, never the test split."""
    cache = NoTest(val_cache.root)
    summary = train(_run(steps=2, checkpoint_every=2, use_twin=True), cache, tmp_path / "m", tmp_path / "ck",
                    progress=False, val_metrics=depth_metrics)
    assert summary["steps"] == 2
