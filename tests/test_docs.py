"""The README stays a five-minute read, every page it and docs/ link to exists, and no hand-written
page restates a run's figure."""

import re

from conftest import REPO


def test_the_readme_is_short():
    assert len((REPO / "README.md").read_text().splitlines()) <= 200


def test_every_relative_link_in_the_readme_and_docs_resolves():
    broken = []
    for page in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for link in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if not link.startswith(("http://", "https://")) and not (page.parent / link).exists():
                broken.append(f"{page.relative_to(REPO)} -> {link}")
    assert broken == []


def test_the_readmes_footage_table_is_the_trials_own():
    """The README's footage-trial block is what make footage-trial writes from its committed results."""
    import json

    from uwdepth.tools import footage_trial

    trial = json.loads((REPO / "reports" / "footage_trial.json").read_text())
    table = footage_trial.readme_table(trial)
    assert table in (REPO / "README.md").read_text()


def test_the_trials_project_copy_holds_every_dependency_no_stage_makes(tmp_path):
    """The footage trial runs the README's command in a copy of the project: every dvc.yaml dep that
    no stage writes (code, conf, the committed start) is in that copy."""
    import yaml

    from uwdepth.tools import footage_trial

    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    bodies = [stage.get("do", stage) for stage in stages.values()]
    made = {next(iter(o)) if isinstance(o, dict) else o for body in bodies for o in body.get("outs", [])}
    deps = {d for body in bodies for d in body.get("deps", []) if "${" not in d}
    unmade = {d for d in deps if d not in made and not any(o.startswith(d + "/") for o in made)}
    copy = footage_trial._project_copy(REPO, tmp_path / "copy")
    assert unmade and sorted(d for d in unmade if not (copy / d).exists()) == []


def test_a_rescored_trial_names_the_commit_that_trained_it_and_the_one_that_scored_it():
    from uwdepth.tools import footage_trial

    assert footage_trial.stamp({"commit": "a1", "scored_at": "a1"}) == "commit `a1`"
    assert footage_trial.stamp({"commit": "a1"}) == "commit `a1`"
    assert footage_trial.stamp({"commit": "a1", "scored_at": "b2"}) == "trained at commit `a1`, scored at commit `b2`"


def test_the_footage_block_is_replaced_whole(tmp_path):
    from uwdepth.tools import footage_trial

    readme = tmp_path / "README.md"
    begin, end = footage_trial.README_BLOCK
    readme.write_text(f"intro\n{begin}\nold table\n{end}\noutro\n")
    footage_trial.update_readme(readme, f"{begin}\nnew\n{end}")
    assert readme.read_text() == f"intro\n{begin}\nnew\n{end}\noutro\n"


# A decimal figure (0.25, 2.13.0) in prose; a CPU's clock (2.00GHz) is part of its name.
DECIMAL = re.compile(r"(?<![\w.])\d+(?:\.\d+)+(?:[eE][-+]?\d+)?(?![\w.]*\d)(?!GHz)")
# Generated blocks: <!-- name: generated ... --> up to <!-- /name -->.
GENERATED = re.compile(r"<!-- ([\w-]+): generated.*?<!-- /\1 -->", re.S)
HISTORY = "docs/history.md"  # the one dated table of hand-written figures, each with its commit and machine
# and the registration, whose figures were fixed, dated and committed before the run they govern
DATED = {HISTORY, "docs/preregistration.md"}


def _code_text() -> str:
    """Everything the code and its configuration hold: settings, constants, the paper's table, versions."""
    files = [*REPO.glob("src/**/*.py"), *REPO.glob("stages/*.py"), *REPO.glob("conf/**/*.yaml"),
             *(REPO / name for name in ("params.yaml", "dvc.yaml", "Makefile", "pyproject.toml"))]
    return "\n".join(p.read_text() for p in files)


def _numbers_in(text: str) -> set[float]:
    return {round(float(t), 9) for t in re.findall(r"(?<![\w.])\d*\.?\d+(?:[eE][-+]?\d+)?", text)}


def figures_not_held(page_text: str, code_text: str) -> list[str]:
    """The decimal figures of a page, outside its generated blocks, that the code does not hold: a
    setting or constant may be quoted (alpha 0.1, torch 2.13.0), a run's measurement may not."""
    held = _numbers_in(code_text)
    found = []
    for token in DECIMAL.findall(GENERATED.sub("", page_text)):
        quoted = token in code_text if token.count(".") > 1 else round(float(token), 9) in held
        if not quoted:
            found.append(token)
    return found


def unheld_in_pages(check) -> dict[str, list[str]]:
    """check(page text, code text) over README and every docs page but the history: what it finds."""
    code = _code_text()
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    found = {str(p.relative_to(REPO)): check(p.read_text(), code) for p in pages if str(p.relative_to(REPO)) not in DATED}
    return {page: figures for page, figures in found.items() if figures}


def test_readme_and_docs_hold_no_decimal_figure_outside_generated_blocks_and_the_history():
    assert unheld_in_pages(figures_not_held) == {}


def test_the_figure_check_tells_a_measurement_from_a_setting():
    code = "ALPHA = 0.15\nTORCH = '2.13.0'\n"
    assert figures_not_held("alpha 0.15 with torch 2.13.0 on a Xeon @ 2.00GHz", code) == []
    assert figures_not_held("AbsRel 0.102 in 55.5 min, torch 2.14.0", code) == ["0.102", "55.5", "2.14.0"]
    block = "<!-- trial: generated by make trial -->\nAbsRel 0.102\n<!-- /trial -->"
    assert figures_not_held(f"{block}\nthen 0.15", code) == []
    assert figures_not_held("alpha 0.150 and 1.5e-1", code) == []  # the same setting, written otherwise


def test_no_stage_writes_the_readme_or_docs():
    """A run on another CPU changes generated files only: no stage's output is a hand-written page."""
    import yaml

    stages = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    outs = [next(iter(o)) if isinstance(o, dict) else o
            for stage in stages.values() for o in stage.get("do", stage).get("outs", [])]
    assert outs and not [o for o in outs if o == "README.md" or o.startswith("docs")]


def _layout_block() -> str:
    text = (REPO / "docs" / "developing.md").read_text()
    start = text.index("## Layout")
    return text[start:text.index("```", text.index("```", start) + 3)]


def test_every_module_is_named_in_the_developers_layout():
    """docs/developing.md's layout names every module of the package, so a newcomer finds each one."""
    layout = set(re.findall(r"[\w]+", _layout_block()))
    modules = [p for p in (REPO / "src" / "uwdepth").rglob("*.py") if p.stem not in ("__init__", "__main__")]
    assert modules and sorted(str(p.relative_to(REPO)) for p in modules if p.stem not in layout) == []


def _slug(heading: str) -> str:
    """A heading's anchor as GitHub makes it: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(page) -> set[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # a shell comment is no heading
    return {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", text, re.M)}


SECTION = re.compile(r"((?:docs/)?[\w-]+\.md)#([\w-]+)")  # docs/results.md#the-protocol, README.md#x, gpus.md#y
CODE_FILES = ["Makefile", "params.yaml", "dvc.yaml", "conf/**/*.yaml", "src/**/*.py", "stages/*.py"]


def test_every_section_a_comment_or_page_names_exists():
    """A comment or a page that points at a section (docs/<page>.md#<anchor>, README.md#<anchor>)
    points at a heading that exists; comments name sections that way, never "(README: ...)"."""
    pages = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    files = [p for pattern in CODE_FILES for p in sorted(REPO.glob(pattern))]
    broken, unnamed = [], []
    for path in [*files, *pages]:
        text = path.read_text()
        for name, anchor in SECTION.findall(text):
            target = REPO / name if "/" in name or name == "README.md" else path.parent / name
            if not target.exists() or anchor not in _anchors(target):
                broken.append(f"{path.relative_to(REPO)} -> {name}#{anchor}")
        if path in files:
            unnamed += [f"{path.relative_to(REPO)}: {m}" for m in re.findall(r"\(README[:,][^)]*", text)]
    assert broken == [] and unnamed == []


# An integer with a unit of size or time (825 MiB, 90 minutes, 12 h) in prose.
SIZED = re.compile(r"(?<![\w.])(\d+)(?:\.\d+)? ?(MiB|MB|GiB|GB|KB|KiB|min|minutes|hours|h|s|seconds)\b")


def sized_figures_not_held(page_text: str, code_text: str) -> list[str]:
    """The sizes and durations of a page, outside generated blocks, whose number the code does not
    hold (a setting such as a timeout may be quoted; a measured size or run time may not)."""
    held = _numbers_in(code_text)
    return [f"{n} {unit}" for n, unit in SIZED.findall(GENERATED.sub("", page_text))
            if round(float(n), 9) not in held]


def test_readme_and_docs_hold_no_hand_written_size_or_duration_outside_the_history():
    assert unheld_in_pages(sized_figures_not_held) == {}


def test_the_size_check_tells_a_measurement_from_a_setting():
    code = "COLLECTIVE_TIMEOUT_S = 1800\nBUDGET_MIN = 90\n"
    assert sized_figures_not_held("a collective waits 1800 s; the budget is 90 minutes", code) == []
    assert sized_figures_not_held("robot 1168 MiB, make repro took 57 min", code) == ["1168 MiB", "57 min"]


def test_the_example_camera_is_flseas_as_the_code_holds_it():
    """examples/camera.yaml reads as an intrinsics file, and its values are the published canyons camera."""
    from uwdepth.data import layout

    assert layout.read_intrinsics(REPO / "examples" / "camera.yaml") == layout.FLSEA_CANYONS_INTRINSICS


def test_the_citation_names_the_project_and_the_paper():
    import yaml

    citation = yaml.safe_load((REPO / "CITATION.cff").read_text())
    assert citation["cff-version"] and citation["license"] == "MIT" and "MIT License" in (REPO / "LICENSE").read_text()
    assert citation["preferred-citation"]["title"] == "Self-Supervised Monocular Depth Underwater"
    assert [a["family-names"] for a in citation["preferred-citation"]["authors"]] == ["Amitai", "Klein", "Treibitz"]
