"""The protocol's choices on val: one rule, written first, whatever it picks."""

import pytest

from uwdepth.evaluation.choices import QUESTIONS, choices_markdown, pick, question


def test_the_lowest_mean_wins_and_an_exact_tie_keeps_the_default():
    q = question("fine_tune_lr")
    assert pick(q, {"2e-4": [0.20, 0.22], "1e-4": [0.19, 0.20]})["chosen"] == "1e-4"
    assert pick(q, {"2e-4": [0.20, 0.22], "1e-4": [0.22, 0.20]})["chosen"] == "2e-4"
    assert pick(q, {"2e-4": [0.19, 0.20], "1e-4": [0.21, 0.20]})["chosen"] == "2e-4"


def test_every_question_offers_its_earlier_default_and_names_real_params():
    from uwdepth.config import parse_params

    for q in QUESTIONS:
        assert q.default in q.options and len(q.options) >= 2 and q.phase in ("in_air", "fine_tune")
        for settings in q.options.values():
            nested = {}
            for key, value in settings.items():
                group, name = key.split(".", 1)
                nested.setdefault(group, {})[name] = value
            parse_params({**nested, "ablations": {"baseline": {}}})  # a misspelt key or a bad value is refused


def test_the_report_marks_the_choice():
    result = pick(question("automask"), {"off": [0.2, 0.21], "on": [0.25, 0.24]})
    text = choices_markdown([result], [100, 101], {"fine_tune": 400}, "2 cores")
    assert "| automask | off | 0.2050 +- 0.0071 | 0.2000, 0.2100 | **chosen** |" in text


@pytest.mark.parametrize("name", [q.name for q in QUESTIONS])
def test_questions_are_found_by_name(name):
    assert question(name).name == name
