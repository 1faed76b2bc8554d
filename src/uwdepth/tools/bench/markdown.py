"""The benchmark's report: reports/bench.md from the measurements in reports/bench.json."""

from __future__ import annotations

from uwdepth.models.conv import MATMUL_RATIO_CHANNELS_LAST
from uwdepth.tools.bench.measure import FLSEA_TRAIN_FRAMES, GPU_SUSTAINED_TFLOP_S, PAPER_EPOCHS, projection


def _mb(value) -> str:
    return "n/a" if value is None else f"{value:.0f} MB"


def _target(value: float, target: float, higher=True) -> str:
    met = value >= target if higher else value <= target
    return f"{'met' if met else 'NOT met'} (target {'>=' if higher else '<='} {target:g})"


def bench_markdown(results: dict) -> str:
    """The whole report: the machine, one table row per measurement, the profile and stage times."""
    host = results["machine"]
    lines = ["# Benchmark", "", f"Machine: {host['cores']} cores, {host['cpu']}, torch {host['torch']}, "
             f"{host['threads']} threads" + (f", GPU {host['gpu']}" if "gpu" in host else ", no GPU") + "."
             + (" Every side measured in the benchmark's own process keeps freed memory, as training does."
                if host.get("keeps_freed_memory") else ""), "",
             "| what | measured | target |", "|---|---|---|"]
    lines += _training_rows(results)
    lines += _speedup_rows(results)
    lines += _data_and_inference_rows(results["data"], results["inference"])
    lines += _rendering_row(results.get("rendering", {}))
    lines += _pipeline_rows(results["dvc"], results["end_to_end"])
    lines += _paper_size_rows(results.get("paper_640x480"), results["train_paper"])
    if "gpu" in results:
        lines += ["", f"GPU: {results['gpu']['note']}."]
    lines += ["", f"Peak RSS of the benchmark process: {results['peak_rss_mb']:.0f} MB.", "",
              "Where a default training step spends its CPU time (self time, top ops; the networks one after the "
              "other, since the profiler sees only its own thread):", "",
              "| op | share |", "|---|---|"]
    lines += [f"| `{op['op']}` | {op['share_%']}% |" for op in results["train_default"]["profile"]]
    lines += _lever_rows(results.get("levers"), results.get("processes"), results.get("allocator"))
    stages = results["end_to_end"].get("stages")
    if stages:
        lines += ["", "End-to-end time per stage:", "", "| stage | seconds |", "|---|---|"]
        lines += [f"| {name} | {seconds:.0f} |" for name, seconds in stages.items()]
    return "\n".join(lines) + "\n"


def _training_rows(results: dict) -> list[str]:
    lines = []
    matmul = results["matmul_gflop_s"]
    for label, step in (("default", results["train_default"]), ("paper config", results["train_paper"])):
        rss = step["peak_rss_mb"]
        lines.append(f"| training step, {label} ({step['encoder']}+{step['decoder']} x{step['width_multiplier']}, "
                     f"{step['width']}x{step['height']}, batch {step['batch']}) | {step['project_frames_per_s']:.1f} "
                     f"frames/s vs {step['reference_frames_per_s']:.1f} eager reference = **{step['speedup']:.2f}x**; "
                     f"loss diff {step['loss_abs_diff']:.1e}; peak RSS {_mb(rss['project'])} vs "
                     f"{_mb(rss['reference'])} | " + (_target(step["speedup"], 1.5) if label == "default" else "-") + " |")
        lines.append(f"| achieved compute, {label} | {step['achieved_gflop_s']:.1f} GFLOP/s = "
                     f"{100 * step['achieved_gflop_s'] / matmul:.1f}% of dense matmul ({matmul:.1f} GFLOP/s) | - |")
    return lines


def _speedup_rows(results: dict) -> list[str]:
    """Today's default step against an earlier commit's and against the original Monodepth2 trainer."""
    lines = []
    before = results.get("against_commit", {})
    for key in ("threads1", "threads2"):
        if key in before:
            b = before[key]
            same = (f"; with befb018 given the same allocator setting {b['speedup_same_allocator']:.2f}x"
                    if "speedup_same_allocator" in b else "")
            layout = ("" if "channels_last_now" not in b else
                      f", {'channels_last' if b['channels_last_now'] else 'NCHW'} networks against "
                      f"{'channels_last' if b['channels_last_before'] else 'NCHW'}")
            lines.append(f"| default step vs commit {before['commit']} ({key.removeprefix('threads')} thread(s), fresh processes, "
                         f"alternating, each as its training runs: ours keeps freed memory{layout}) | "
                         f"{b['now_frames_per_s']:.1f} vs {b['before_frames_per_s']:.1f} frames/s = "
                         f"**{b['speedup']:.2f}x**{same}; losses {b['loss_now']:.6f} vs {b['loss_before']:.6f} | "
                         f"{_target(b['speedup'], 1.5)} |")
    if "note" in before:
        lines.append(f"| default step vs an earlier commit | {before['note']} | - |")
    md2 = results.get("monodepth2", {})
    if "speedup" in md2:
        lines.append(f"| full width (ResNet-18 x1.0, {md2['width']}x{md2['height']}, batch {md2['batch']}, fp32) vs "
                     f"Monodepth2's `Trainer.process_batch` + backward | {md2['uwdepth_frames_per_s']:.1f} vs "
                     f"{md2['monodepth2_frames_per_s']:.1f} frames/s = **{md2['speedup']:.3f}x** (medians"
                     + (f" of {len(md2['round_speedups'])} alternating rounds; round by round "
                        f"{min(md2['round_speedups']):.2f}-{max(md2['round_speedups']):.2f}x"
                        if md2.get("round_speedups") else "") + f") | {_target(md2['speedup'], 1.5)} |")
        ours_s, theirs_s = md2["batch"] / md2["uwdepth_frames_per_s"], md2["batch"] / md2["monodepth2_frames_per_s"]
        if "networks_s" in md2:
            lines.append(f"| full width: the networks alone (forward and backward, a trivial loss) vs Monodepth2's whole "
                         f"step | {md2['networks_s']:.3f} vs {theirs_s:.3f} s = "
                         f"{theirs_s / md2['networks_s']:.2f}x: the most any loss and warping could reach | - |")
        if "onednn_weight_grads_s" in md2:
            lines.append(f"| lever at full width: small maps' weight gradients as one matrix product (C_in*kh*kw >= "
                         f"{MATMUL_RATIO_CHANNELS_LAST} x B*H_out*W_out, channels_last) vs oneDNN's | {ours_s:.3f} vs {md2['onednn_weight_grads_s']:.3f}"
                         f" s per step = **{md2['onednn_weight_grads_s'] / ours_s:.2f}x** | kept (see the default width's "
                         f"lever `matmul_weight_grads`) |")
        if md2.get("one_after_another_s"):
            lanes = md2["lanes"]
            lines.append(f"| lever at full width: the depth and pose networks side by side ({lanes[0]} and {lanes[1]} "
                         f"thread(s), the loss on all) vs one after the other on every thread | {ours_s:.3f} vs "
                         f"{md2['one_after_another_s']:.3f} s per step = **{md2['one_after_another_s'] / ours_s:.2f}x** "
                         "| kept where training uses it (method/lanes.py: CPU, >= 2 threads, one process, "
                         "ResNet-18 + Monodepth2 at the pose width) |")
        if "pose_per_source_s" in md2:
            lines.append(f"| lever at full width: both sources' pairs in one pose-net call (batch norm per pair) vs "
                         f"one call per source | {ours_s:.3f} vs {md2['pose_per_source_s']:.3f} s per step = "
                         f"**{md2['pose_per_source_s'] / ours_s:.2f}x** | kept |")
        if "autograd_photometric_s" in md2:
            lines.append(f"| lever at full width: the photometric error's backward by hand vs derived by autograd | "
                         f"{ours_s:.3f} vs {md2['autograd_photometric_s']:.3f} s per step = "
                         f"**{md2['autograd_photometric_s'] / ours_s:.2f}x** | kept |")
    elif md2:
        lines.append(f"| full width vs Monodepth2's trainer | {md2['note']} | - |")
    return lines


LEVER_VERDICTS = {"channels_last": "kept: training converts both networks",
                  "bf16_autocast": "not kept on CPU (used on CUDA only)",
                  "pose_one_call": "kept: each pair keeps its own batch-norm statistics, the same computation",
                  "matmul_weight_grads": f"kept: weight gradients as one matrix product where C_in*kh*kw >= "
                                         f"{MATMUL_RATIO_CHANNELS_LAST} x B*H_out*W_out (models/conv.py); measured "
                                         "on channels_last networks against channels_last alone, since training "
                                         "runs them so (contiguous tensors keep 32 x)",
                  "photometric_by_hand": "kept: the photometric error's backward written out (ssim._PhotometricError)",
                  "lanes": "kept: training runs the two networks side by side on CPU with >= 2 threads, one process, "
                           "ResNet-18 + Monodepth2 at the pose width (uwdepth.method.lanes)",
                  "compiled_loss": "not kept by default: each loss configuration compiles once per cache"}


def _lever_rows(levers: dict | None, processes: dict | None, allocator: dict | None = None) -> list[str]:
    """One row per lever of the default step, its measured effect and whether training uses it."""
    if not levers:
        return []
    lines = ["", "Levers of the default step (resnet18 x0.25, 96x64, batch 8, the full method's loss), each "
             "against the step without any of them (NCHW, one pose-net call per source, the eager loss, autograd's "
             "photometric backward, oneDNN's weight gradients), "
             "alternating in one process (the allocator: in fresh processes, the same step with and without it):", "",
             "| lever | seconds per step | speedup | loss change | kept |", "|---|---|---|---|---|"]
    for name, verdict in LEVER_VERDICTS.items():
        if name in levers:
            lever = levers[name]
            against = lever.get("against_seconds", levers["step"]["seconds"])
            lines.append(f"| {name} | {lever['seconds']:.3f} vs {against:.3f} | "
                         f"{lever['speedup']:.2f}x | {lever['loss_diff']:.1e} | {verdict} |")
    if levers.get("compile_first_call_s") is not None:
        lines.append(f"| (compiling the loss) | first call {levers['compile_first_call_s']:.0f} s, with the on-disk "
                     f"cache ({levers['inductor_cache']}) as earlier runs on this machine left it (cold: a minute "
                     "or more) | | | |")
    if processes:
        cores = processes["cores"]
        lines.append(f"| three seeds as 3 processes x 1 thread vs one process x {cores} threads | "
                     f"{processes['three_processes_1_thread_frames_per_s']:.1f} vs "
                     f"{processes[f'one_process_{cores}_threads_frames_per_s']:.1f} frames/s | "
                     f"{processes['three_processes_1_thread_frames_per_s'] / processes[f'one_process_{cores}_threads_frames_per_s']:.2f}x "
                     "| 0 | kept: a train stage runs its seeds side by side |")
    for key, side in sorted((allocator or {}).items()):
        lines.append(f"| allocator: freed memory kept in the process (`uwdepth.memory`), {key.removeprefix('threads')} thread(s), fresh "
                     f"processes | {side['keep_s']:.3f} vs {side['default_s']:.3f} | {side['speedup']:.2f}x | 0 | kept: "
                     "training's loop sets it |")
    return lines


def _rendering_row(render: dict) -> list[str]:
    if not render:
        return []
    same = "the same sha256 over every file" if render["identical"] else "FILES DIFFER"
    return [f"| rendering the embedded benchmark ({render['scenes']} scenes x {render['frames']} frames, "
            f"{render['size'][0]}x{render['size'][1]}), as download_split does ({render['workers']} processes) vs "
            f"the first renderer (one process, plain march) | {render['project_s']:.1f} vs {render['plain_s']:.1f} s = "
            f"**{render['speedup']:.2f}x**; {same} | "
            f"{_target(render['speedup'], 2) if render['identical'] else 'NOT met (frames differ)'} |"]


def _data_and_inference_rows(data: dict, inference: dict) -> list[str]:
    lines = [f"| loader from the cache | {data['loader_frames_per_s']:.0f} frames/s = "
             f"{data['loader_vs_training']:.0f}x the training step | {_target(data['loader_vs_training'], 10)} |",
             f"| homomorphic filter | {data['homomorphic_project_frames_per_s']:.0f} vs "
             f"{data['homomorphic_straightforward_frames_per_s']:.0f} frames/s straightforward = "
             f"**{data['homomorphic_speedup']:.1f}x**; max diff {data['homomorphic_max_abs_diff_uint8']} (uint8 levels) "
             f"| {_target(data['homomorphic_speedup'], 5)} |"]
    for batch, speed in inference.items():
        lines.append(f"| inference {batch}, default model | eager {speed['eager_frames_per_s']:.0f} frames/s, "
                     f"ONNX Runtime {speed['onnx_frames_per_s']:.0f} frames/s | "
                     + (_target(speed['eager_frames_per_s'], 30) if batch == "batch1" else "-") + " |")
    return lines


def _pipeline_rows(dvc: dict, end_to_end: dict) -> list[str]:
    lines = []
    if "note" in dvc:
        lines.append(f"| `dvc repro` overhead | not measured: {dvc['note']} | - |")
    if "noop_repro_s" in dvc:
        lines.append(f"| no-op `dvc repro` | {dvc['noop_repro_s']:.2f} s | {_target(dvc['noop_repro_s'], 2, False)} |")
    if "report_params_repro_s" in dvc:
        lines.append(f"| `dvc repro` after touching only `report` params | {dvc['report_params_repro_s']:.1f} s, re-ran "
                     f"{', '.join(dvc['report_params_reran']) or 'nothing'} | - |")
    if "total_s" in end_to_end:
        minutes = end_to_end["total_s"] / 60
        lines.append(f"| end to end `dvc repro` from a clean data/ | {minutes:.1f} min "
                     f"(measured {end_to_end.get('when', '?')}) | {_target(minutes, 60, False)} |")
    return lines


def _paper_size_rows(paper: dict | None, counted: dict) -> list[str]:
    """The paper configuration at 640x480 as measured, and its GPU projection from the FLOPs counted
    at the benchmark's smaller size (scaled by pixels and batch)."""
    if not paper:
        return []
    if not paper.get("batch"):
        return [f"| paper configuration at 640x480 | no batch of {paper['did_not_fit']} fit in {paper['limit_gb']} GB | - |"]
    refused = (f" ({', '.join(map(str, paper['did_not_fit']))} did not fit in {paper['limit_gb']} GB)"
               if paper["did_not_fit"] else "")
    cpu_hours = projection(paper["frames_per_s"])["hours"]
    lines = [f"| paper configuration at {paper['width']}x{paper['height']} (HRNet-18 + DiffNet x1.0), batch "
             f"{paper['batch']}{refused} | {paper['seconds_per_step']:.1f} s per step, {paper['frames_per_s']:.2f} "
             f"frames/s, peak RSS {_mb(paper['peak_rss_mb'])}; the paper's FLSea training ({FLSEA_TRAIN_FRAMES} frames "
             f"x {PAPER_EPOCHS} epochs) would take **{cpu_hours:.0f} hours** here | - |"]
    step_tflop = (counted["gflops_per_step"] / 1e3 * (paper["width"] * paper["height"])
                  / (counted["width"] * counted["height"]) * paper["batch"] / counted["batch"])
    steps = FLSEA_TRAIN_FRAMES * PAPER_EPOCHS / paper["batch"]
    hours = {rate: steps * step_tflop / rate / 3600 for rate in GPU_SUSTAINED_TFLOP_S}
    lines.append(f"| paper configuration on a GPU: a projection, not a measurement | {step_tflop:.2f} TFLOP per step "
                 f"(counted at {counted['width']}x{counted['height']}, scaled by pixels); at an assumed sustained "
                 + " or ".join(f"{rate} TFLOP/s {h:.1f} h" for rate, h in hours.items())
                 + " for the FLSea training; a lower bound, since memory-bound ops (warping, pooling, loading) "
                   "are not counted | - |")
    return lines
