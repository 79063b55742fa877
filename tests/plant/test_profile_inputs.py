"""A bad profile file gets a clear error that names the file; a byte-order mark is no error."""

import json
from pathlib import Path

import pytest

from endoservo.errors import EndoservoError
from endoservo.plant.config import config_to_dict
from endoservo.plant.profiles import load_profile


def paper_dict() -> dict:
    paper = load_profile("paper")
    return {"name": "mine", "description": "", "plant": config_to_dict(paper.plant), "fit": {}}


def write(tmp_path: Path, data: dict, name: str = "mine.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_a_profile_with_a_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(paper_dict()).encode("utf-8"))
    assert load_profile(path).plant == load_profile("paper").plant


def test_an_unknown_top_level_key_is_rejected(tmp_path):
    path = write(tmp_path, {**paper_dict(), "extra_top": 1})
    match = (
        r"profile file '.*mine\.json' has unknown key\(s\) \['extra_top'\]; "
        r"valid: name, description, plant, fit"
    )
    with pytest.raises(EndoservoError, match=match):
        load_profile(path)


@pytest.mark.parametrize(
    ("section", "key", "value", "match"),
    [
        ("tendon", "friction_coefficient", float("nan"), r"friction_coefficient=nan is not finite"),
        ("kinematics", "hole_height_mm", 1e300, r"hole_height_mm=1e\+300 mm is out of range"),
        ("kinematics", "hole_height_mm", 2.6, r"hole_height_mm=2.6 must be smaller than rolling"),
        ("tendon", "mu", 1, r"plant config 'tendon' has unknown keys \['mu'\]"),
    ],
)  # fmt: skip
def test_an_invalid_plant_section_names_the_file(tmp_path, section, key, value, match):
    data = paper_dict()
    data["plant"][section][key] = value
    path = write(tmp_path, data)
    with pytest.raises(EndoservoError, match=r"^profile file '.*mine\.json': " + match):
        load_profile(path)


def test_a_number_no_float_holds_is_named_not_raised_from_float(tmp_path):
    data = paper_dict()
    data["plant"]["tendon"]["friction_coefficient"] = 10**400  # json writes all its digits
    path = write(tmp_path, data)
    match = r"profile file '.*mine\.json': friction_coefficient=10{400} is not finite"
    with pytest.raises(EndoservoError, match=match):
        load_profile(path)


@pytest.mark.parametrize("key", ["name", "description"])
def test_a_name_or_description_that_is_not_a_string_is_rejected(tmp_path, key):
    path = write(tmp_path, {**paper_dict(), key: {"a": 1}})
    match = rf"profile file '.*mine\.json': '{key}' is a dict; valid: a JSON string"
    with pytest.raises(EndoservoError, match=match):
        load_profile(path)


def test_a_duplicate_key_is_rejected(tmp_path):
    path = tmp_path / "dup.json"
    text = json.dumps(paper_dict())
    path.write_text(text[:-1] + ', "name": "again"}')
    match = r"dup\.json is corrupted: the profile is not valid JSON \(key 'name' appears"
    with pytest.raises(EndoservoError, match=match):
        load_profile(path)


def test_deeply_nested_json_is_invalid_json_not_a_recursion_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    match = r"deep\.json is corrupted: the profile is not valid JSON"
    with pytest.raises(EndoservoError, match=match):
        load_profile(path)


def test_a_directory_is_named_a_directory(tmp_path):
    (tmp_path / "profiles.json").mkdir()
    match = r"profiles\.json is a directory; expected the path of a profile JSON file"
    with pytest.raises(EndoservoError, match=match):
        load_profile(tmp_path / "profiles.json")


def test_an_unreadable_profile_says_it_cannot_be_read(tmp_path, monkeypatch):
    path = write(tmp_path, paper_dict())

    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    # chmod 000 does not stop root, who runs the tests in some containers
    monkeypatch.setattr(Path, "read_bytes", denied)
    monkeypatch.setattr(Path, "read_text", denied)
    with pytest.raises(EndoservoError, match=r"mine\.json cannot be read \(Permission denied\)"):
        load_profile(path)
