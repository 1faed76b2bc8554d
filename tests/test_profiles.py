"""Profiles: conf/ composes (with Hydra, as `dvc exp run` does) into valid params; the default
composes into exactly the params.yaml that `make repro` runs."""

import itertools
from pathlib import Path

import pytest
import yaml

from conftest import REPO
from uwdepth.config import parse_params

CONF = REPO / "conf"
GROUPS = {group: sorted(p.stem for p in (CONF / group).glob("*.yaml")) for group in ("data", "model", "hardware")}


def compose(tmp_path: Path, overrides: list[str]) -> dict:
    """What `dvc exp run -S <override> ...` writes to params.yaml, through DVC's own composer."""
    from dvc.utils.hydra import compose_and_dump

    out = tmp_path / "params.yaml"
    compose_and_dump(out, str(CONF), None, "config", str(tmp_path), overrides)
    return yaml.safe_load(out.read_text())


def test_the_default_profile_is_the_shipped_params_yaml(tmp_path):
    from dvc.utils.hydra import compose_and_dump

    out = tmp_path / "params.yaml"
    compose_and_dump(out, str(CONF), None, "config", str(tmp_path), [])
    assert out.read_text() == (REPO / "params.yaml").read_text(), "run `make params` after editing conf/"


def test_every_param_can_be_set_with_dash_s(tmp_path):
    """Hydra only overrides keys the composed config has: every field of the typed params must be there."""
    import dataclasses

    from uwdepth.config import Params

    composed = compose(tmp_path, [])

    import typing

    hints = typing.get_type_hints(Params)
    gaps = []
    for f in dataclasses.fields(Params):
        if f.name not in composed:
            gaps.append(f.name)
        elif dataclasses.is_dataclass(hints[f.name]):
            sub = typing.get_type_hints(hints[f.name])
            for g in dataclasses.fields(hints[f.name]):
                if g.name not in composed[f.name]:
                    gaps.append(f"{f.name}.{g.name}")
                elif dataclasses.is_dataclass(sub[g.name]):
                    gaps += [f"{f.name}.{g.name}.{h.name}" for h in dataclasses.fields(sub[g.name])
                             if h.name not in composed[f.name][g.name]]
    assert gaps == []


@pytest.mark.parametrize("data, model, hardware", list(itertools.product(*GROUPS.values())))
def test_every_profile_composes_into_valid_params(tmp_path, data, model, hardware):
    params = parse_params(compose(tmp_path, [f"data={data}", f"model={model}", f"hardware={hardware}"]))
    assert params.data.source == data


def test_the_readme_profiles(tmp_path):
    """The three commands the README shows, as overrides."""
    paper_flsea = parse_params(compose(tmp_path, ["data=flsea", "data.flsea.root=/data/FLSea-VI", "model=paper"]))
    assert (paper_flsea.model.encoder, paper_flsea.model.decoder, paper_flsea.model.width) == ("hrnet18", "diffnet", 1.0)
    assert (paper_flsea.preprocess.width, paper_flsea.preprocess.height, paper_flsea.train.lr) == (640, 480, 5e-5)
    assert paper_flsea.eval.test_frames == 150 and paper_flsea.eval.bg_scenes == ["tiny_canyon"]
    assert len(paper_flsea.ablations) == 11  # all of Table I and the two explanatory rows: no benchmark budget there
    footage = parse_params(compose(tmp_path, ["data=folder", "data.folder.path=/dives/dive.mp4",
                                              "data.folder.intrinsics=/dives/camera.yaml"]))
    assert footage.data.folder.every == "auto" and footage.model.width == 0.25
    # one model of the dive: the full row as Table I's rows define it, one seed, from the rendered twin
    paper_rows = parse_params(compose(tmp_path, []))
    assert list(footage.ablations) == ["full"] and footage.ablations["full"] == paper_rows.ablations["full"]
    assert footage.train.seeds == [0] and footage.data.embedded_twin and footage.pretrain.enabled
    every_row = parse_params(compose(tmp_path, ["data=folder", "rows=paper"]))
    assert list(every_row.ablations) == list(paper_rows.ablations) + ["lvw_aug", "corr_aug", "lvw_control", "aug_authors"]
    assert every_row.ablation("aug_authors")[1].homomorphic.apply_to == "input_and_target"
    assert every_row.ablation("lvw_control")[0].lvw.mean_one
    gpu = parse_params(compose(tmp_path, ["data=flsea", "data.flsea.root=/data/FLSea-VI", "model=paper",
                                          "hardware=gpu"]))
    assert gpu.train.device == "cuda"


def test_the_quick_profile_is_a_smoke_run_of_the_same_pipeline(tmp_path):
    standard, quick = parse_params(compose(tmp_path, [])), parse_params(compose(tmp_path, ["profile=quick"]))
    assert quick.ablations == standard.ablations and quick.train.steps < standard.train.steps
    assert quick.train.seeds == quick.pretrain.seeds == [0, 1]  # an interval needs two seeds (from the fixed start)
    assert quick.pretrain.steps < standard.pretrain.steps


def test_the_default_steps_are_the_committed_pilots_choice():
    """train.steps of the embedded benchmark come from reports/pilot (make pilot), for this very setting."""
    import json

    from uwdepth.config import load_params
    from uwdepth.evaluation.learning_curve import choose_steps, holds_for, read_val_curves, seed_count, steps_note

    params = load_params(REPO / "params.yaml")
    choice = json.loads((REPO / "reports" / "pilot" / "choice.json").read_text())
    assert holds_for(choice, params) and params.train.steps == choice["steps"]
    # the committed choice is the rules applied to the committed curves, not a number typed in
    curves = read_val_curves(REPO / "reports" / "pilot" / "curves", choice["seeds"])
    again = choose_steps(curves, params.pilot.max_steps)
    assert (again.plateau, again.steps) == (choice["plateau"], choice["step_rule_steps"])
    power = choice["power"]
    plan = seed_count(curves, again, power["val_layout_abs_rel"], rows=len(params.ablations),
                      seconds_per_seed_step=power["seconds_per_seed_step"], train_minutes=params.pilot.train_minutes)
    assert (plan["steps"], plan["seeds"]) == (choice["steps"], power["seeds"]) == (params.train.steps,
                                                                                    len(params.train.seeds))
    assert steps_note(choice, params)[1]
    assert params.train.lr_step >= params.train.steps  # the pilot's constant rate: no drop within the run
