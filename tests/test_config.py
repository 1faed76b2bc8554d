import dataclasses
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import REPO
from uwdepth.config import Params, load_params, parse_params
from uwdepth.errors import ConfigError
from uwdepth.evaluation.claims import CLAIMS


def test_shipped_params_are_valid():
    params = load_params(REPO / "params.yaml")
    assert isinstance(params, Params)
    # the default trains exactly the rows that the paper's claims compare
    assert set(params.ablations) == {row for claim in CLAIMS for row in claim.rows}
    assert list(params.ablations) == ["baseline", "alpha", "corr", "lvw", "aug", "corr_lvw", "full"]
    assert params.ablation("baseline")[0].alpha == 0.15 and params.ablation("full")[0].alpha == 0.1


def test_a_row_without_alpha_takes_the_shared_one():
    params = parse_params({"loss": {"alpha": 0.3}, "ablations": {"x": {"loss": {"lvw": {"enabled": True}}},
                                                                 "y": {"loss": {"alpha": 0.05}}}})
    assert params.ablation("x")[0].alpha == 0.3 and params.ablation("y")[0].alpha == 0.05


def test_ablation_overrides_only_its_keys():
    params = load_params(REPO / "params.yaml")
    loss, augment = params.ablation("full")
    assert loss.lvw.enabled and loss.corr.enabled and augment.homomorphic.enabled
    loss, augment = params.ablation("lvw")
    assert loss.lvw.enabled and not loss.corr.enabled and not augment.homomorphic.enabled
    assert loss.lvw.kernel == params.loss.lvw.kernel and loss.smoothness == params.loss.smoothness
    assert augment.homomorphic.cutoff_range == params.augment.homomorphic.cutoff_range
    with pytest.raises(ConfigError, match="no ablation named 'nope'"):
        params.ablation("nope")


def test_a_row_overrides_any_loss_and_augment_key():
    params = parse_params({"ablations": {
        "heavy": {"loss": {"corr": {"enabled": True, "weight": 0.5}, "lvw": {"enabled": True, "kernel": 7}},
                  "augment": {"flip": False, "homomorphic": {"enabled": True, "cutoff_range": [0.1, 0.2]}}},
        "plain": {}}})
    loss, augment = params.ablation("heavy")
    assert (loss.corr.weight, loss.lvw.kernel, loss.lvw.normalize) == (0.5, 7, params.loss.lvw.normalize)
    assert not augment.flip and augment.homomorphic.cutoff_range == [0.1, 0.2] and augment.color_jitter
    assert params.ablation("plain") == (params.loss, params.augment)


@pytest.mark.parametrize("row, message", [
    ({"loss": {"lvw": {"kernel": 24}}}, r"ablations.r.loss.lvw.kernel = 24 must be odd"),
    ({"loss": {"corr": {"weight": -1.0}}}, r"ablations.r.loss.corr.weight = -1.0 is out of range"),
    ({"loss": {"lvw": True}}, "ablations.r.loss.lvw must be a mapping"),
    ({"loss": {"alfa": 0.1}}, "unknown key 'alfa' in ablations.r.loss"),
    ({"augment": {"homomorphic": {"cutoff_range": [0.9, 0.1]}}}, "ablations.r.augment.homomorphic.cutoff_range"),
    ({"alpha": 0.1, "lvw": True}, r"unknown key 'alpha' in ablations.r \(allowed: loss, augment\)"),
    ({"loss": [1]}, "ablations.r.loss must be a mapping"),
    ("lvw", "ablations.r must be a mapping"),
])
def test_a_bad_row_override_names_the_row_and_key(row, message):
    with pytest.raises(ConfigError, match=message):
        parse_params({"ablations": {"r": row}})


def test_the_dataclass_defaults_are_the_shipped_params():
    """One source of defaults: what conf/ composes (params.yaml, checked against conf/ in
    test_profiles) is what the typed config holds when a key is left out. The rows themselves
    live in conf/config.yaml alone (the dataclasses hold none)."""
    shipped, default = load_params(REPO / "params.yaml"), Params()
    assert default.ablations == {}
    strip = lambda p: {k: v for k, v in dataclasses.asdict(p).items() if k != "ablations"}  # noqa: E731
    assert strip(shipped) == strip(default)
    with pytest.raises(ConfigError, match="at least one training run"):
        parse_params({})


@pytest.mark.parametrize("override, message", [
    ({"loss": {"alpha": 1.5}}, r"loss.alpha = 1.5 is out of range \[0.0, 1.0\]"),
    ({"loss": {"alpha": "high"}}, "loss.alpha must be a number"),
    ({"loss": {"alfa": 0.1}}, "unknown key 'alfa' in loss"),
    ({"bogus": 1}, "unknown key 'bogus' in top level"),
    ({"augment": {"homomorphic": {"cutoff_range": [-5.0, 10.0]}}}, "cutoff_range"),
    ({"augment": {"homomorphic": {"variant": "magic"}}}, "one of 'paper', 'authors'"),
    ({"loss": {"lvw": {"kernel": 24}}}, "must be odd"),
    ({"preprocess": {"width": 100}}, "multiple of 32"),
    ({"train": {"steps": 2.5}}, "train.steps must be an integer"),
    ({"train": {"frame_ids": [1, 0]}}, "frame_ids must start with 0"),
    ({"ablations": {}}, "at least one"),
    ({"ablations": {"x": {"loss": {"lvw": {"enabled": "yes"}}}}}, "ablations.x.loss.lvw.enabled must be true or false"),
    ({"data": {"source": "ftp"}}, "data.source must be one of"),
    ({"eval": {"test_frames": 0}}, "eval.test_frames = 0 is out of range"),
    ({"train": {"seeds": []}}, "seeds must list at least one"),
    ({"train": {"seeds": [0, -1]}}, r"train.seeds\[1\] = -1 is out of range"),
    ({"ablations": {"x; rm -rf ~": {}}}, "ablations entry 'x; rm -rf ~' is not a valid name"),
    ({"ablations": {"a/b": {}}}, "is not a valid name"),
    ({"data": {"flsea": {"scenes": ["../../etc"]}}}, r"data.flsea.scenes\[0\] '../../etc' is not a valid name"),
    ({"data": {"train_only_scenes": ["a b"]}}, "is not a valid name"),
    ({"eval": {"bg_scenes": [".."]}}, "is not a valid name"),
    ({"augment": {"homomorphic": {"cutoff_range": [0, float("inf")]}}}, r"cutoff_range\[1\] = inf must be a finite"),
    ({"loss": {"alpha": float("nan")}}, "loss.alpha = nan must be a finite number"),
    ({"preprocess": {"reference_width": 0}}, "reference_width = 0 is out of range"),
    ({"train": {"seeds": [0, 0]}}, r"train.seeds must be distinct"),
    ({"ablations": {"-x": {}}}, "is not a valid name"),
    ({"ablations": {"uwnet": {}}}, "a name the pipeline uses for its own outputs"),
    ({"ablations": {"ulap": {}}}, "a name the pipeline uses for its own outputs"),
    ({"eval": {"zero_shot": {"nope": "/weights"}}}, "eval.zero_shot.nope is no zero-shot comparison row"),
    ({"uwnet": {"blocks": 7}}, "needs preprocess.width and height to be multiples of 128"),
    ({"data": {"folder": {"every": 0}}}, r"data.folder.every = 0 is out of range \[1, 10000\]"),
    ({"train": {"workers": "many"}}, "train.workers must be an integer or one of 'auto'"),
    ({"model": {"encoder": "resnet18", "decoder": "diffnet"}}, "model.decoder diffnet .* needs model.encoder hrnet18"),
    ({"train": {"keep": "first"}}, "train.keep"),
])
def test_invalid_params_are_refused(override, message):
    with pytest.raises(ConfigError, match=message):
        parse_params(override)


def test_stage_exits_2_with_one_line_and_writes_nothing(tmp_path):
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({"loss": {"alpha": 2.0}}))
    result = subprocess.run([sys.executable, str(REPO / "stages" / "download_split.py")], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip() == "error: params.yaml: loss.alpha = 2.0 is out of range [0.0, 1.0]"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]


def test_broken_yaml_is_one_line(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("loss: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_params(path)


@pytest.mark.parametrize("kernel, width, expected", [(25, 640, 25), (25, 96, 3), (25, 128, 5), (25, 192, 7),
                                                     (25, 1280, 51), (3, 96, 3), (25, 102.4, 5)])
def test_lvw_window_at_the_training_width(kernel, width, expected):
    from uwdepth.config import lvw_kernel_at, resolution_scale

    # Nearest odd number >= 3 to 25 * W / 640: 3.75 -> 3, 5.0 -> 5, 7.5 -> 7 (halves round up: 4.0 -> 5).
    assert lvw_kernel_at(kernel, resolution_scale(640, width)) == expected


def test_cutoffs_are_fractions_of_nyquist_at_any_size():
    import numpy as np

    from uwdepth.data.augment import PAPER_CUTOFF_RANGE, butterworth_highpass, cutoff_span, draw_cutoffs

    assert PAPER_CUTOFF_RANGE == (0.0, 0.78125) and cutoff_span("paper", PAPER_CUTOFF_RANGE) == [0.0, 0.7812]
    assert cutoff_span("authors", PAPER_CUTOFF_RANGE) == [round(5 / 320, 4), round(95 / 320, 4)]
    drawn = draw_cutoffs(np.random.default_rng(0), 1000, "paper", PAPER_CUTOFF_RANGE)
    assert drawn.min() >= 0 and drawn.max() <= 0.78125 and drawn.max() > 0.75
    authors = draw_cutoffs(np.random.default_rng(0), 200, "authors", PAPER_CUTOFF_RANGE)
    assert set(np.unique(authors)) <= {x / 320 for x in range(5, 100, 5)}
    # Half the Nyquist frequency has gain one half along either axis, at any frame size.
    for h, w in ((64, 96), (480, 640), (32, 32)):
        gain = butterworth_highpass(h, w, 0.5)
        assert np.isclose(gain[0, w // 4], 0.5) and np.isclose(gain[h // 4, 0], 0.5)


def test_hand_edits_to_params_yaml_are_named_before_an_experiment_drops_them(tmp_path, monkeypatch, capsys):
    import shutil

    from uwdepth.composition import differing_keys, hand_edits

    assert differing_keys({"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"b": 1, "c": 5}, "e": 3}) == ["a.c", "d", "e"]
    shutil.copytree(REPO / "conf", tmp_path / "conf")
    (tmp_path / ".dvc" / "tmp").mkdir(parents=True)
    shutil.copy(REPO / "params.yaml", tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)
    assert hand_edits() == []  # the shipped params.yaml is conf/'s composition
    edited = yaml.safe_load((tmp_path / "params.yaml").read_text())
    edited["train"]["steps"] = 500
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(edited, sort_keys=False))
    assert hand_edits() == ["train.steps"] == hand_edits()  # the second answer from the cache
    assert hand_edits(environ={"DVC_EXP_NAME": "x"}) == []  # inside dvc exp run DVC has composed it already
    load_params(environ={"DVC_STAGE": "train@full"})
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "differs from what conf/ composes at train.steps" in err
    assert "dvc exp run composes params.yaml again from conf/ and drops these" in err
    load_params(environ={})
    assert capsys.readouterr().err == ""


def test_the_exp_run_guard_reads_dvc_s_command_line():
    from uwdepth.tools.exp_run import exp_run_args, refusal

    assert exp_run_args(["dvc", "exp", "run", "-S", "train.steps=5", "--dry"]).set_param == ["train.steps=5"]
    assert exp_run_args(["dvc", "-q", "experiments", "run"]) is not None  # DVC's alias
    assert exp_run_args(["dvc", "exp", "run", "--no-hydra"]) is None and exp_run_args(["dvc", "repro"]) is None
    assert exp_run_args(["stages/train.py"]) is None and exp_run_args(["dvc", "exp", "show"]) is None
    line = refusal([f"k{i}" for i in range(8)])
    assert "\n" not in line and "k5 and 2 more" in line and "git checkout params.yaml" in line


def _hand_edited(text: str) -> str:
    """params.yaml with one hand edit: the first steps: N becomes N + 1."""
    return re.sub(r"\n  steps: (\d+)\n", lambda m: f"\n  steps: {int(m.group(1)) + 1}\n", text, count=1)


def test_make_params_refuses_to_drop_hand_edits_unless_forced(tmp_path):
    import shutil

    from uwdepth.tools.exp_run import compose_params

    shutil.copytree(REPO / "conf", tmp_path / "conf")
    shutil.copy(REPO / "params.yaml", tmp_path / "params.yaml")
    edited = _hand_edited((tmp_path / "params.yaml").read_text())
    (tmp_path / "params.yaml").write_text(edited)
    assert "make params would drop" in compose_params(tmp_path)
    assert (tmp_path / "params.yaml").read_text() == edited
    assert compose_params(tmp_path, force=True) is None  # records what it wrote, in .dvc/tmp (made if missing)
    assert (tmp_path / "params.yaml").read_text() == (REPO / "params.yaml").read_text()
    # An edit to conf/ alone is composed, also twice running: the file is as make params last wrote it.
    config = tmp_path / "conf" / "config.yaml"
    for lr in ("0.0003", "0.0004"):
        config.write_text((REPO / "conf" / "config.yaml").read_text().replace("  lr_gamma: 0.1\n", f"  lr_gamma: {lr}\n"))
        assert compose_params(tmp_path) is None
        assert yaml.safe_load((tmp_path / "params.yaml").read_text())["train"]["lr_gamma"] == float(lr)


def test_dvc_exp_run_plans_a_fresh_clone_and_refuses_to_drop_hand_edits(tmp_path):
    """Through DVC itself: `dvc exp run --dry` prints every stage before any input exists; a hand
    edit stops `dvc exp run` before params.yaml is composed again, and stays; the composed file, the
    params an earlier experiment left in the workspace, what this run's -S compose, and edits to
    conf/ alone run as usual."""
    import shutil

    from conftest import run_cmd

    work = tmp_path / "repo"
    work.mkdir()
    for item in ("conf", "hydra_plugins"):
        shutil.copytree(REPO / item, work / item, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "params.yaml", work / "params.yaml")
    (work / "dvc.yaml").write_text(yaml.safe_dump({"stages": {
        "first": {"cmd": "python -c 'print(1)' > a.txt", "params": ["train.steps"], "outs": ["a.txt"]},
        "second": {"cmd": "python -c 'print(2)' > b.txt", "deps": ["a.txt"], "outs": ["b.txt"]}}}))
    for args in (["git", "init", "-q"], ["git", "config", "user.email", "ci@example.com"],
                 ["git", "config", "user.name", "ci"], ["dvc", "init", "-q"],
                 ["dvc", "config", "hydra.enabled", "true"], ["git", "add", "-A"], ["git", "commit", "-qm", "i"]):
        run_cmd(args, work)
    plan = run_cmd(["dvc", "experiments", "run", "--dry"], work)  # DVC's alias of exp
    assert "Running stage 'second'" in plan and not (work / "a.txt").exists()
    run_cmd(["dvc", "exp", "run", "-S", "train.steps=5"], work)
    run_cmd(["dvc", "exp", "run"], work)  # the previous experiment's params are not a hand edit
    # params.yaml as a run left it that failed before DVC kept it: the same run again composes it
    from dvc.utils.hydra import compose_and_dump

    compose_and_dump(str(work / "params.yaml"), str(work / "conf"), None, "config", str(work), ["train.steps=6"])
    run_cmd(["dvc", "exp", "run", "-S", "train.steps=6"], work)
    config = work / "conf" / "config.yaml"
    config.write_text(config.read_text().replace("  lr_gamma: 0.1\n", "  lr_gamma: 0.5\n"))
    run_cmd(["dvc", "exp", "run"], work)  # an edit to conf/ alone is what composing is for
    assert yaml.safe_load((work / "params.yaml").read_text())["train"]["lr_gamma"] == 0.5
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    composed = (work / "params.yaml").read_text()
    # A DVC without what the guard reads stops the run in one line naming its version, params.yaml kept.
    renamed = ("import types, dvc.utils.hydra as h; f = h.compose_and_dump; h.compose_and_dump = "
               "types.FunctionType(f.__code__.replace(co_name='dump_config'), f.__globals__, 'dump_config', "
               "f.__defaults__)")
    for missing, args in (("import dvc.stage.cache as c; del c._can_hash", "'--dry'"), (renamed, "'-S', 'train.threads=1'")):
        moved = subprocess.run([sys.executable, "-c", f"import sys; {missing}; from dvc.cli import main; "
                                f"sys.argv = ['dvc', 'exp', 'run', {args}]; sys.exit(main(sys.argv[1:]))"],
                               cwd=work, env=env, capture_output=True, text=True)
        import dvc

        assert moved.returncode != 0, missing
        assert f"cannot check params.yaml for hand edits with DVC {dvc.__version__}" in moved.stderr, moved.stderr
        assert "Traceback" not in moved.stderr and (work / "params.yaml").read_text() == composed
    edited = yaml.safe_load((work / "params.yaml").read_text())
    edited["train"]["steps"], edited["train"]["lr"] = 777, 0.5
    (work / "params.yaml").write_text(yaml.safe_dump(edited, sort_keys=False))
    before = (work / "params.yaml").read_text()
    refused = subprocess.run(["dvc", "exp", "run", "-S", "train.threads=1"], cwd=work, env=env,
                             capture_output=True, text=True)
    assert refused.returncode != 0
    assert "ERROR: params.yaml has hand edits at train.lr, train.steps, which dvc exp run would drop" in refused.stderr
    assert "Traceback" not in refused.stderr and (work / "params.yaml").read_text() == before
    # The same run from Python (DVC's own API) is refused just the same.
    api = subprocess.run([sys.executable, "-c", "from dvc.repo import Repo; "
                          "Repo('.').experiments.run(params=['train.threads=1'])"],
                         cwd=work, env=env, capture_output=True, text=True)
    assert api.returncode != 0 and "params.yaml has hand edits at train.lr, train.steps" in api.stderr
    assert (work / "params.yaml").read_text() == before
    # ... also after a composition of uwdepth's own in the same process has loaded Hydra's plugins.
    later = subprocess.run([sys.executable, "-c", "from pathlib import Path; from dvc.repo import Repo; "
                            "from uwdepth.composition import compose; compose(Path('conf')); "
                            "Repo('.').experiments.run(params=['train.threads=1'])"],
                           cwd=work, env=env, capture_output=True, text=True)
    assert later.returncode != 0 and "params.yaml has hand edits at train.lr, train.steps" in later.stderr, later.stderr
    assert (work / "params.yaml").read_text() == before


def test_the_hand_edit_check_runs_without_a_git_binary(tmp_path, monkeypatch):
    import shutil

    from uwdepth.tools.exp_run import hand_edited_keys

    shutil.copytree(REPO / "conf", tmp_path / "conf")
    edited = _hand_edited((REPO / "params.yaml").read_text())
    (tmp_path / "params.yaml").write_text(edited)
    monkeypatch.setenv("PATH", str(tmp_path / "no-binaries-here"))
    assert hand_edited_keys(tmp_path) == ["train.steps"]
