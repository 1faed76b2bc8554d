"""The registered run is the one that ran: params.yaml and the fixed start are what
docs/preregistration.md registered, the start is what its provenance says, and the registration
came before the run."""

import json
import re
import subprocess

import pytest
import yaml

from conftest import REPO
from uwdepth.checksum import sha256_of

PAGE = REPO / "docs" / "preregistration.md"


def registered() -> dict:
    block = re.search(r"## Registered settings.*?```yaml\n(.*?)```", PAGE.read_text(), re.S)
    assert block, "docs/preregistration.md has no registered-settings block"
    return yaml.safe_load(block.group(1))


def test_the_params_are_the_registered_ones():
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    for dotted, value in registered()["params"].items():
        section = params
        for key in dotted.split("."):
            section = section[key]
        assert section == value, f"params.yaml {dotted} = {section!r}, registered {value!r}"
    assert list(params["ablations"]) == registered()["rows"]


def test_the_fixed_start_is_the_registered_one_and_its_provenance_holds():
    start = registered()["start"]
    folder = REPO / start["path"]
    provenance = json.loads((folder / "provenance.json").read_text())
    assert provenance["seed"] == start["seed"] and start["seed"] not in (0, 1, 2)
    for name, digest in provenance["sha256"].items():
        assert sha256_of(folder / name) == digest == start["sha256"][name], name
    assert {"commit", "data", "recipe", "val_abs_rel"} <= set(provenance)


def test_the_seeds_are_new():
    reg = registered()
    seeds = set(reg["params"]["train.seeds"])
    assert not seeds & {0, 1, 2, reg["start"]["seed"], *reg["pilot_seeds"], *reg["choice_seeds"]}


def _git(*args) -> str:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True).stdout.strip()


def _ancestor(older: str, newer: str) -> bool:
    return subprocess.run(["git", "merge-base", "--is-ancestor", older, newer], cwd=REPO).returncode == 0


@pytest.mark.skipif(not (REPO / ".git").exists(), reason="not a git checkout")
def test_the_registration_came_before_the_run_and_the_report_names_it():
    added = _git("log", "--diff-filter=A", "--format=%h", "--", "docs/preregistration.md").splitlines()
    assert added, "docs/preregistration.md is not committed"
    run = json.loads((REPO / "reports" / "run.json").read_text())
    assert not run["commit"].endswith("+changes"), "the run's code was not committed"
    assert _ancestor(added[-1], run["commit"]), "the run's code is older than its registration"
    named = re.search(r"Registered: .*? as of commit `([0-9a-f]+)`", (REPO / "reports" / "results.md").read_text())
    assert named and named.group(1) == _git("log", "-1", "--format=%h", run["commit"], "--", "docs/preregistration.md")
