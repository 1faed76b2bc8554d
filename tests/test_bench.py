import json

import torch

from uwdepth.tools import bench


def test_tiny_benchmark_runs_and_states_every_target(tmp_path):
    assert bench.main(["--tiny", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "bench.json").read_text())
    assert results["train_default"]["loss_abs_diff"] < 1e-5  # same loss as the eager reference
    assert results["data"]["homomorphic_max_abs_diff_uint8"] <= 1
    text = (tmp_path / "bench.md").read_text()
    for row in ("training step, default", "loader from the cache", "homomorphic filter", "inference batch1"):
        assert row in text
    assert text.count("met (target") + text.count("NOT met (target") >= 4
    if torch.get_num_threads() >= 2:  # the networks side by side, as training runs them, and the lever's rows
        assert sum(results["train_default"]["lanes"]) == torch.get_num_threads()
        assert "lanes" in results["levers"] and "side by side" in text
