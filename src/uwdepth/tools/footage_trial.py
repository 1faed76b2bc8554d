"""Does the own-footage command help? Rendered dives unlike the benchmark, the README's command run
on each as written, and the result scored against the ground truth the command never saw.

`make footage-trial` (`python -m uwdepth.tools.footage_trial`) renders each dive of DIVES, copies the
project into a scratch folder, runs `dvc exp run -S data=folder -S data.folder.path=<frames> -S
data.folder.intrinsics=<camera>` there, then scores the start and the published model on every
frame of the dive with `uwdepth evaluate`, beside the report's label-free verdict. It writes
reports/footage_trial.{md,json}, naming the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from uwdepth.atomic import atomic_write_json, atomic_write_text
from uwdepth.data import layout, synthetic
from uwdepth.errors import UwdepthError, run_cli
from uwdepth.evaluation.report import label_free_check
from uwdepth.machine import describe_machine, git_commit
from uwdepth.tools.dive import write_dive

# Fixed before any trial was run; each differs from the benchmark (0.25 m per frame, 1.3-2.0 m up,
# tilted 14 degrees, 192x120, the four waters in turn) in speed, height, tilt, water and size.
DIVES = {
    "reef": dict(seed=21, water="green", speed=0.10, altitude=2.6, pitch_deg=-22.0, vehicle_light=False),
    "skim": dict(seed=33, water="oceanic", speed=0.18, altitude=1.1, pitch_deg=-8.0, vehicle_light=True),
    "murk": dict(seed=45, water="turbid", speed=0.06, altitude=1.8, pitch_deg=-30.0, vehicle_light=False),
}
FRAMES, WIDTH, HEIGHT = 240, 320, 192
PROJECT = ["dvc.yaml", "params.yaml", "stages", "src", "conf", "hydra_plugins", ".dvcignore", ".gitignore",
           "data/.gitignore", "reports/pilot", ".dvc/plots", ".dvc/config", "starts"]


def _run(args: list[str], cwd: Path, code: Path | None = None) -> str:
    """args run in cwd; code: the src folder its Python imports uwdepth from (the trial's snapshot,
    not an editable install that may change while the trial runs)."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "TQDM_DISABLE": "1",
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
           **({"PYTHONPATH": str(code)} if code is not None else {})}
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        tail = (done.stderr.strip() or done.stdout.strip()).splitlines()[-3:]
        raise UwdepthError(f"{' '.join(args[:4])} failed in {cwd}: {' / '.join(tail)}")
    return done.stdout


def _project_copy(root: Path, into: Path) -> Path:
    """A fresh git repository holding the project's code and params as they are in root."""
    for item in PROJECT:
        source, target = root / item, into / item
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif source.exists():
            shutil.copy2(source, target)
    for args in (["git", "init", "-q"], ["git", "config", "user.email", "trial@example.com"],
                 ["git", "config", "user.name", "trial"], ["git", "add", "-A"], ["git", "commit", "-qm", "trial"]):
        _run(args, into)
    return into


def _abs_rel(project: Path, model: Path, dive: Path, out: Path) -> dict:
    if out.exists():
        shutil.rmtree(out)
    _run([sys.executable, "-m", "uwdepth.tools.cli", "evaluate", "--data", str(dive), "--model", str(model),
          "--out", str(out)], project, project / "src")
    overall = json.loads((out / "metrics.json").read_text())["overall"]
    return {k: round(overall[k], 4) for k in ("abs_rel", "rmse", "a1")}


def _held_out_copy(dive: Path, name: str, frames: int, into: Path) -> Path:
    """A dataset of the dive's last ``frames`` frames only (links), in the same layout."""
    scene = dive / "canyons" / name / name
    held = into / "canyons" / name / name
    if into.exists():
        shutil.rmtree(into)
    (held / layout.IMAGE_DIR).mkdir(parents=True)
    (held / "depth").mkdir()
    for image in sorted((scene / layout.IMAGE_DIR).iterdir())[-frames:]:
        (held / layout.IMAGE_DIR / image.name).symlink_to(image)
        depth = scene / "depth" / f"{image.stem}{layout.DEPTH_SUFFIX}"
        (held / "depth" / depth.name).symlink_to(depth)
    return into


def score(name: str, project: Path, dive: Path, work: Path, row: str = "full") -> dict:
    """The start and the published model of a finished footage run, on the dive's ground truth:
    every frame, and the held-out frames alone (where the label-free check scores them)."""
    run = json.loads((project / "reports" / "train" / f"{row}.json").read_text())["runs"]["s0"]
    data = json.loads((project / "reports" / "data.json").read_text())
    held = data["scenes"][next(iter(data["scenes"]))]["val"]
    held_dive = _held_out_copy(dive, name, held, work / "held-out" / name)
    models = {"start": project / "data" / "models" / "pretrain" / "s0", "published": project / "data" / "models" / row / "s0"}
    scores = {f"{which}{part}": _abs_rel(project, model, where, work / f"eval-{name}-{which}{part}")
              for which, model in models.items() for part, where in (("", dive), ("_held_out", held_dive))}
    first = (project / "reports" / "ablation.md").read_text().splitlines()
    return {**scores, "held_out_frames": held, "kept": run["kept"], "label_free": label_free_check(run),
            "frame_gap": next(iter(data.get("frame_gap", {}).values()), {}).get("chosen"),
            "report_line": next((ln for ln in first if ln.startswith("- ")), "")}


def trial(name: str, spec: synthetic.SceneSpec, work: Path, base: Path, row: str = "full",
          *, extra: tuple[str, ...] = ()) -> dict:
    """One dive through the README's command in a copy of base (extra: further -S overrides); its
    start and published model scored on its ground truth (:func:`score`)."""
    dive = work / "dives" / name
    frames = write_dive(dive, spec, progress=False)
    project = _project_copy(base, work / f"project-{name}")
    began = time.perf_counter()
    _run(["dvc", "exp", "run", "-S", "data=folder", "-S", f"data.folder.path={frames}",
          "-S", f"data.folder.intrinsics={dive / 'camera.yaml'}", *extra], project, project / "src")
    minutes = (time.perf_counter() - began) / 60
    return {"dive": name, **{k: v for k, v in spec.__dict__.items() if k != "name"}, "minutes": round(minutes, 1),
            **score(name, project, dive, work, row)}


def agreement(results: list[dict]) -> dict:
    """How the label-free signal orders the start and the published model against AbsRel on the
    held-out frames, per dive (dives that published their start are left out: no order to judge),
    and Spearman's rho over every (dive, model) pair, scenes mixed."""
    judged = [r for r in results if r["label_free"] and not r["label_free"]["published_start"]]
    same = [r for r in judged if (r["label_free"]["difference"] < 0)
            == (r["published_held_out"]["abs_rel"] < r["start_held_out"]["abs_rel"])]
    signal = [r["label_free"]["start"] for r in results if r["label_free"]] + \
             [r["label_free"]["model"] for r in results if r["label_free"]]
    truth = [r["start_held_out"]["abs_rel"] for r in results if r["label_free"]] + \
            [r["published_held_out"]["abs_rel"] for r in results if r["label_free"]]
    rho = pd.Series(signal).rank().corr(pd.Series(truth).rank())  # Pearson's r of the ranks
    return {"judged": len(judged), "agree": len(same), "spearman_pooled": round(float(rho), 3), "points": len(signal)}


README_BLOCK = ("<!-- footage-trial: generated by make footage-trial from reports/footage_trial.json -->",
                "<!-- /footage-trial -->")


def stamp(trial: dict) -> str:
    """Which code made a trial: the commit it trained at and, where it was scored again later
    (--rescore), the commit that scored it."""
    scored = trial.get("scored_at")
    if scored is None or scored == trial["commit"]:
        return f"commit `{trial['commit']}`"
    return f"trained at commit `{trial['commit']}`, scored at commit `{scored}`"


def readme_table(trial: dict) -> str:
    """The short table the README carries between README_BLOCK's markers. trial: footage_trial.json's record."""
    results, machine = trial["dives"], trial["machine"]
    lines = [README_BLOCK[0], "", f"Measured at {stamp(trial)} on {machine['cpu']} ({machine['cores']} cores):", "",
             "| dive | AbsRel, start | AbsRel, published | held-out AbsRel, start | held-out AbsRel, published | "
             "label-free verdict |", "|---|---|---|---|---|---|"]
    for r in results:
        lf = r["label_free"] or {}
        verdict = "start published" if lf.get("published_start") else ("beat its start" if lf.get("beat_start")
                                                                        else "not shown to beat its start")
        lines.append(f"| {r['dive']} | {r['start']['abs_rel']:.3f} | {r['published']['abs_rel']:.3f} | "
                     f"{r['start_held_out']['abs_rel']:.3f} | {r['published_held_out']['abs_rel']:.3f} | {verdict} |")
    return "\n".join([*lines, "", README_BLOCK[1]])


def update_readme(readme: Path, table: str) -> None:
    """Replace the README's generated footage block (between README_BLOCK's markers) with table."""
    text = readme.read_text()
    begin, end = text.find(README_BLOCK[0]), text.find(README_BLOCK[1])
    if begin < 0 or end < begin:
        raise UwdepthError(f"{readme}: no footage-trial block ({README_BLOCK[0]} ... {README_BLOCK[1]})")
    atomic_write_text(readme, text[:begin] + table + text[end + len(README_BLOCK[1]):])


def markdown(trial: dict) -> str:
    """reports/footage_trial.md. trial: footage_trial.json's record."""
    results, machine = trial["dives"], trial["machine"]
    found = agreement(results)
    lines = ["# Own footage on rendered dives", "",
             f"{stamp(trial)[0].upper()}{stamp(trial)[1:]}; machine: {machine['cpu']}, {machine['cores']} cores, torch {machine['torch']}. "
             "Generated by `make footage-trial` (src/uwdepth/tools/footage_trial.py). Each dive is rendered unlike "
             "the benchmark, the README's footage command runs on it as written, then the start "
             "(`data/models/pretrain/s0`) and the published model are scored with `uwdepth evaluate` on the "
             "dive's ground truth, which the command never saw: on every frame, and on the held-out frames alone.",
             "", "| dive | water | m/frame | height m | tilt deg | frame gap | held out | AbsRel start | AbsRel "
             "published | held-out AbsRel start | held-out AbsRel published | kept step | label-free difference "
             "[interval] | minutes |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lf = r["label_free"] or {}
        interval = f"{lf['difference']:+.4f} [{lf['ci_low']:+.4f}, {lf['ci_high']:+.4f}]" if lf else "-"
        lines.append(f"| {r['dive']} | {r['water']} | {r['speed']} | {r['altitude']} | {r['pitch_deg']} | "
                     f"{r['frame_gap']} | {r['held_out_frames']} | {r['start']['abs_rel']:.4f} | "
                     f"{r['published']['abs_rel']:.4f} | {r['start_held_out']['abs_rel']:.4f} | "
                     f"{r['published_held_out']['abs_rel']:.4f} | {r['kept'].get('step')} | {interval} | "
                     f"{r.get('minutes', '-')} |")
    beat = sum(r["published"]["abs_rel"] < r["start"]["abs_rel"] for r in results)
    lines += ["", f"- The published model beat its start in AbsRel on every frame of {beat} of {len(results)} dives.",
              f"- The label-free difference's sign agrees with held-out AbsRel's on {found['agree']} of "
              f"{found['judged']} dives that published trained weights.",
              f"- Spearman's rho of the label-free error against held-out AbsRel over all {found['points']} "
              f"(dive, model) points: {found['spearman_pooled']} (scenes mixed, so a weak test of ranking).", "",
              "The report's first line on each dive:", ""]
    lines += [f"- {r['dive']}: {r['report_line'].removeprefix('- ')}" for r in results]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uwdepth.tools.footage_trial", description=__doc__.splitlines()[0])
    parser.add_argument("--dives", nargs="*", default=list(DIVES), choices=list(DIVES))
    parser.add_argument("--out", type=Path, default=Path("reports"))
    parser.add_argument("--keep", type=Path, default=None, help="keep the scratch projects here (default: removed)")
    parser.add_argument("--rescore", action="store_true", help="score the runs kept in --keep again, without training")
    parser.add_argument("--readme", type=Path, default=Path("README.md"),
                        help="the README whose generated footage-trial block to rewrite")
    args = parser.parse_args(argv)
    if args.rescore and args.keep is None:
        raise UwdepthError("--rescore needs --keep, the folder of an earlier trial")
    work = args.keep or Path(tempfile.mkdtemp(prefix="footage-trial-"))
    previous = json.loads((args.out / "footage_trial.json").read_text()) if args.rescore else {}
    results = []
    try:
        if not args.rescore:
            base = _project_copy(Path.cwd(), work / "base")  # one snapshot of the code for every dive
            commit = git_commit()
        else:
            commit = previous.get("commit") or previous["dives"][0].get("commit")
        for name in args.dives:
            spec = synthetic.SceneSpec(name, frames=FRAMES, width=WIDTH, height=HEIGHT, **DIVES[name])
            if args.rescore:
                earlier = next(r for r in previous["dives"] if r["dive"] == name)
                results.append({**earlier, **score(name, work / f"project-{name}", work / "dives" / name, work)})
            else:
                results.append(trial(name, spec, work, base))
            print(f"footage trial {name}: start {results[-1]['start']['abs_rel']}, "
                  f"published {results[-1]['published']['abs_rel']}", flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    record = {"commit": commit, "scored_at": git_commit(), "machine": previous.get("machine") or describe_machine(),
              "dives": results, "agreement": agreement(results)}
    atomic_write_json(args.out / "footage_trial.json", record)
    atomic_write_text(args.out / "footage_trial.md", markdown(record))
    if args.readme is not None:
        update_readme(args.readme, readme_table(record))
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
