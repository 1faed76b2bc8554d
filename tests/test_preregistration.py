"""The registered run is the one that ran: params.yaml and the fixed start are what
docs/preregistration.md registered, the start is what its provenance says, and the registration
came before the run."""

import json
import re
import subprocess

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
