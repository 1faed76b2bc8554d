"""make gpu-check: one line and nothing written without a GPU; end to end with the device calls faked
(CPU underneath, tiny sizes, the pipeline's wall time stood in for), each result written as it comes."""

import json

import torch

from conftest import REPO
from uwdepth.tools import gpu_check


def test_without_a_gpu_it_says_so_in_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert gpu_check.main(["--out", str(tmp_path / "reports")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("no GPU: ") and out.count("\n") == 1
    assert not (tmp_path / "reports").exists()


def _fake_cuda(monkeypatch, peaks):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda index=0: "torch's name")
    monkeypatch.setattr(torch.cuda, "synchronize", lambda device=None: None)
    monkeypatch.setattr(torch.cuda, "empty_cache", lambda: None)
    monkeypatch.setattr(torch.cuda, "reset_peak_memory_stats", lambda device=None: peaks.append("reset"))
    monkeypatch.setattr(torch.cuda, "max_memory_allocated", lambda device=None: 3 * 2**30)
    monkeypatch.setattr(gpu_check, "nvidia_smi", lambda fields: "NVIDIA Fake 80GB\nNVIDIA Fake 80GB\n")
    monkeypatch.setattr(gpu_check, "gpu_device", lambda: torch.device("cpu"))
    monkeypatch.setattr(gpu_check, "DEFAULT_SIZE", (32, 64, 2))
    monkeypatch.setattr(gpu_check, "PAPER_SIZE", (64, 64, 1))
    monkeypatch.setattr(gpu_check, "LOADER_STEPS", 2)
    monkeypatch.setattr(gpu_check, "RESUME_STEPS", 4)
    monkeypatch.setattr(gpu_check, "has_native_bf16", lambda device: True)


def test_end_to_end_on_a_faked_gpu_it_measures_everything_and_writes_as_it_goes(tmp_path, capsys, monkeypatch):
    peaks, written = [], []
    _fake_cuda(monkeypatch, peaks)
    monkeypatch.setattr(gpu_check, "device_order", lambda work: {"claimed": "0", "torch_sees": 1, "uuid": "GPU-a",
                                                                "nvidia_smi_uuid": "GPU-a", "same_card": True})

    def pipeline():
        written.append(json.loads((tmp_path / "bench_gpu.json").read_text()))  # what a kill here would leave
        raise RuntimeError("dvc exp run failed")

    monkeypatch.setattr(gpu_check, "pipeline_wall_time", pipeline)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # no network lanes: bf16 autocast does not carry into their threads
    try:
        assert gpu_check.main(["--out", str(tmp_path), "--rounds", "1"]) == 0
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    assert [line.split(" (")[0] for line in out.splitlines()[1:-1]] == [
        "default_fp32", "default_bf16", "default_fp16", "paper_fp32", "paper_bf16", "paper_fp16", "loader", "resume",
        "device_order", "pipeline"]
    assert set(written[0]) >= {"default_fp32", "paper_bf16", "loader", "resume", "device_order"}
    text = (tmp_path / "bench_gpu.md").read_text()
    assert text.startswith("# GPU check: torch's name (nvidia-smi: NVIDIA Fake 80GB, NVIDIA Fake 80GB)")
    assert peaks == ["reset"] * 6
    for what in ("default step, fp32, with Adam (64x32, batch 2)", "default step, bf16", "default step, fp16",
                 "paper configuration, fp32", "paper configuration, bf16, with Adam (64x64, batch 1)"):
        line = next(line for line in text.splitlines() if what in line)
        assert "peak 3072 MB" in line and float(line.split("|")[2].split()[0]) > 0
    results = json.loads((tmp_path / "bench_gpu.json").read_text())
    assert results["loader"]["steps"] == 2 and results["loader"]["precision"] == "fp32"  # auto on the CPU underneath
    assert results["loader"]["bare_seconds_per_step"] == results["paper_fp32"]["seconds_per_step"]
    assert "train(), paper configuration, fp32, 2 steps" in text
    assert results["resume"]["resumed_from"] == 2 and results["resume"]["identical"]  # the CPU keeps bit-identity
    assert "claimed 0, torch sees 1, same card as nvidia-smi: True" in text
    assert "| default pipeline, hardware=gpu, a tenth of its steps | failed: RuntimeError: dvc exp run failed |" in text


def test_the_pipeline_runs_a_tenth_of_the_default_schedule():
    import yaml

    params = yaml.safe_load((REPO / "params.yaml").read_text())
    args = gpu_check.tenth_schedule(REPO / "params.yaml")
    assert args[::2] == ["-S"] * 4
    expected = [f"{section}.{key}={params[section][key] // 10}" for section in ("train", "pretrain")
                for key in ("steps", "lr_step")]
    assert args[1::2] == expected


def test_a_card_without_bf16_skips_its_bf16_step(monkeypatch):
    monkeypatch.setattr(gpu_check, "has_native_bf16", lambda device: False)
    result = gpu_check.step_speed(gpu_check.ModelConfig(), (32, 64, 2), "bf16", 1, torch.device("cpu"))
    assert result["skipped"] == "this card has no bf16"
