"""The protocol's choices on the val split (`make choices`, outside `dvc repro`): every option of
uwdepth.evaluation.choices.QUESTIONS trained at the same seeds, scored by val AbsRel, chosen by
that module's rule. --phase in_air trains starts in air (before `make start`); --phase fine_tune
trains the baseline row from the fixed start (train.init_from, after `make start`). Writes
reports/choices/<phase>.json and reports/choices.md; the params are set from them by hand."""

import argparse
import json
import sys
from pathlib import Path

from uwdepth.atomic import atomic_write_text, to_json
from uwdepth.config import load_params, resolution_scale
from uwdepth.data.cache import Cache
from uwdepth.device import claim_compute
from uwdepth.errors import ConfigError, run_cli
from uwdepth.evaluation.choices import QUESTIONS, choices_markdown, option_runs, pick, run_option
from uwdepth.machine import describe_machine

REPORTS = Path("reports/choices")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--phase", choices=["in_air", "fine_tune"], required=True)
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101])
    parser.add_argument("--fine-tune-steps", type=int, default=400)
    args = parser.parse_args(argv)
    params = load_params()
    cache = Cache("data/cache")
    if not cache.has("val"):
        raise ConfigError("data.val_frames: the choices read the val split's AbsRel, and this data has none")
    start = None
    if args.phase == "fine_tune":
        if not params.train.init_from or not Path(params.train.init_from).is_dir():
            raise ConfigError(f"train.init_from: the fine-tune choices train from the fixed start; "
                              f"{params.train.init_from!r} is not a folder (run `make start` first)")
        start = Path(params.train.init_from)
    compute = claim_compute(params.train.device, params.train.precision, params.hardware.gpu_locks)
    train = compute.applied_to(params.train)
    scale = resolution_scale(params.preprocess.reference_width, cache.width)
    results = []
    for q in (q for q in QUESTIONS if q.phase == args.phase):
        scores = {label: run_option(f"{q.name}={label}",
                                    option_runs(params, settings, q.phase, args.seeds, args.fine_tune_steps,
                                                scale=scale, train=train),
                                    cache, start, params.train.device, hardware=params.hardware, reports=REPORTS)
                  for label, settings in q.options.items()}
        results.append(pick(q, scores))
        means = ", ".join(f"{label} {score['mean']:.4f}" for label, score in results[-1]["options"].items())
        print(f"choices: {q.name}: {results[-1]['chosen']} ({means})")
    atomic_write_text(REPORTS / f"{args.phase}.json",
                      to_json({"seeds": args.seeds, "fine_tune_steps": args.fine_tune_steps,
                               "machine": describe_machine(), "choices": results}))
    done = [json.loads((REPORTS / f"{p}.json").read_text()) for p in ("in_air", "fine_tune")
            if (REPORTS / f"{p}.json").exists()]
    machine = done[0]["machine"]
    atomic_write_text(Path("reports/choices.md"),
                      choices_markdown([c for d in done for c in d["choices"]], args.seeds,
                                       {"fine_tune": args.fine_tune_steps},
                                       f"{machine['cores']} cores, {machine['cpu']}, torch {machine['torch']}"))
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
