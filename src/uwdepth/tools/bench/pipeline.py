"""The benchmark's pipeline timings: DVC's own overhead and the default pipeline end to end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from uwdepth.tools.bench.measure import machine


def bench_dvc(repo: Path) -> dict:
    """No-op `dvc repro` wall time, and `dvc repro` after touching only the report params."""
    if not (repo / "dvc.lock").exists() or not (repo / "data" / "cache").exists():
        # On a fresh clone `dvc repro` would run the whole pipeline, not measure a no-op.
        return {"note": "no pipeline outputs here: run `make repro` first to measure DVC's overhead"}
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}

    def timed(args):
        start = time.perf_counter()
        result = subprocess.run(args, cwd=repo, capture_output=True, text=True, env=env)
        return time.perf_counter() - start, result

    noop, result = timed(["dvc", "repro"])
    up_to_date = "up to date" in result.stdout
    params = repo / "params.yaml"
    original = params.read_text()
    marker = "  preview_frames: "
    if marker not in original:
        return {"noop_repro_s": noop, "noop_was_up_to_date": up_to_date}
    line = next(l for l in original.splitlines() if l.startswith(marker))
    try:
        params.write_text(original.replace(line, f"{marker}{int(line.split(':')[1].split('#')[0]) + 1}"))
        touched, result = timed(["dvc", "repro"])
        reran = [l.split("'")[1] for l in result.stdout.splitlines() if l.startswith("Running stage")]
    finally:
        params.write_text(original)
    timed(["dvc", "repro"])  # put the report back as the committed params make it
    return {"noop_repro_s": noop, "noop_was_up_to_date": up_to_date, "report_params_repro_s": touched,
            "report_params_reran": reran}


def timed_repro(workdir: Path, force: bool = False, command: list[str] | None = None) -> dict:
    """Run `dvc repro` (or command, e.g. a `dvc exp run`) in workdir, timing each stage from the
    "Running stage" lines."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "TQDM_DISABLE": "1",
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", "PYTHONPATH": str(workdir / "src")}
    start = time.perf_counter()
    proc = subprocess.Popen(command or ["dvc", "repro", *(["--force"] if force else [])], cwd=workdir, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    stages, current, began = {}, None, start
    for line in proc.stdout:
        print(line, end="", flush=True)
        if line.startswith("Running stage"):
            now = time.perf_counter()
            if current:
                stages[current] = now - began
            current, began = line.split("'")[1], now
    proc.wait()
    end = time.perf_counter()
    if current:
        stages[current] = end - began
    if proc.returncode:
        raise SystemExit(f"dvc repro failed (exit {proc.returncode})")
    return {"total_s": end - start, "stages": stages}


PIPELINE_OUTPUTS = ("data/raw", "data/splits", "data/cache", "data/models", "data/eval", "data/checkpoints")


def bench_end_to_end(repo: Path, out: Path, in_place: bool = False) -> dict:
    """Time the default pipeline from a clean data/: in a fresh clone, or here (in_place,
    which also leaves this checkout's outputs up to date)."""
    import datetime
    import shutil
    import tempfile

    if in_place:
        for path in PIPELINE_OUTPUTS:
            shutil.rmtree(repo / path, ignore_errors=True)
        # forced, so that no stage is restored from DVC's run cache instead of being timed
        result = timed_repro(repo, force=True)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            clone = Path(tmp) / "clone"
            subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
            result = timed_repro(clone, force=True)
    result.update(when=datetime.date.today().isoformat(), machine=machine())
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_e2e.json").write_text(json.dumps(result, indent=2))
    return result
