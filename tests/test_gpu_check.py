"""make gpu-check: one line and nothing written without a GPU; its GPU branch with the device calls
faked (CPU underneath, tiny sizes, the pipeline's wall time stood in for)."""

import torch

from conftest import REPO
from uwdepth.tools import gpu_check


def test_without_a_gpu_it_says_so_in_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert gpu_check.main(["--out", str(tmp_path / "reports")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("no GPU: ") and out.count("\n") == 1
    assert not (tmp_path / "reports").exists()


def test_on_a_faked_gpu_it_measures_everything_and_names_the_card(tmp_path, capsys, monkeypatch):
    peaks = []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda index=0: "torch's name")
    monkeypatch.setattr(torch.cuda, "synchronize", lambda device=None: None)
    monkeypatch.setattr(torch.cuda, "reset_peak_memory_stats", lambda device=None: peaks.append("reset"))
    monkeypatch.setattr(torch.cuda, "max_memory_allocated", lambda device=None: 3 * 2**30)
    monkeypatch.setattr(gpu_check, "nvidia_smi", lambda fields: "NVIDIA Fake 80GB\nNVIDIA Fake 80GB\n")
    monkeypatch.setattr(gpu_check, "gpu_device", lambda: torch.device("cpu"))
    monkeypatch.setattr(gpu_check, "DEFAULT_SIZE", (32, 64, 2))
    monkeypatch.setattr(gpu_check, "PAPER_SIZE", (64, 64, 1))
    monkeypatch.setattr(gpu_check, "pipeline_wall_time",
                        lambda: {"total_s": 300.0, "stages": {"pretrain": 120.0}, "overrides": "hardware=gpu"})
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # no network lanes: bf16 autocast does not carry into their threads
    try:
        assert gpu_check.main(["--out", str(tmp_path), "--rounds", "1"]) == 0
    finally:
        torch.set_num_threads(threads)
    text = (tmp_path / "bench_gpu.md").read_text()
    assert text.startswith("# GPU check: torch's name (nvidia-smi: NVIDIA Fake 80GB, NVIDIA Fake 80GB)") and peaks == ["reset"]
    assert "default step, fp32 (64x32, batch 2)" in text and "default step, bf16 autocast" in text
    assert "paper configuration at 64x64, batch 1, bf16" in text and "peak 3072 MB" in text
    assert "5.0 min wall" in text and "- pretrain: 120" in text
    for row in ("fp32", "bf16 autocast"):
        figure = next(line for line in text.splitlines() if f"default step, {row}" in line).split("|")[2]
        assert float(figure.split()[0]) > 0


def test_the_pipeline_runs_a_tenth_of_the_default_schedule():
    import yaml

    params = yaml.safe_load((REPO / "params.yaml").read_text())
    args = gpu_check.tenth_schedule(REPO / "params.yaml")
    assert args[::2] == ["-S"] * 4
    expected = [f"{section}.{key}={params[section][key] // 10}" for section in ("train", "pretrain")
                for key in ("steps", "lr_step")]
    assert args[1::2] == expected
