"""Named plant parameter sets ("profiles") that make a result reproducible.

A profile is a JSON file: ``{"name", "description", "plant": <PlantConfig as a dict>,
"fit": <optional identification metadata>}``. Built-in profiles live in
``endoservo/plant/profile_data/``:

``paper``
    Tuned so that the uncompensated hysteresis on the reference sine is about as large
    as the paper's Table II (17–30°), rising with the bend.
``recorded``
    Identified by ``endoservo plant fit`` from the real bench recordings (one shared
    parameter set for the four bends).

Anywhere a profile name is accepted, a path to a profile JSON file is accepted too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from endoservo.errors import EndoservoError
from endoservo.io import write_json_atomic
from endoservo.plant.config import PlantConfig, config_to_dict, plant_config_from_dict

BUILTIN_PROFILES = ("paper", "recorded")
DEFAULT_PROFILE = "paper"


@dataclass(frozen=True)
class Profile:
    """A named plant configuration, with how it was obtained."""

    name: str
    description: str
    plant: PlantConfig
    fit: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "name": self.name,
            "description": self.description,
            "plant": config_to_dict(self.plant),
            "fit": self.fit,
        }


def _builtin_path(name: str) -> Path:
    return Path(str(resources.files("endoservo.plant") / "profile_data" / f"{name}.json"))


def load_profile(name_or_path: str | Path) -> Profile:
    """Load a built-in profile by name, or a profile JSON file by path.

    Raises
    ------
    EndoservoError
        For an unknown name, a missing file, invalid JSON or an invalid config.
    """
    text = str(name_or_path)
    if text in BUILTIN_PROFILES:
        path = _builtin_path(text)
    else:
        path = Path(text)
        if path.suffix != ".json" and not path.exists():
            raise EndoservoError(
                f"profile={text!r} is unknown; valid: {', '.join(BUILTIN_PROFILES)} "
                "or the path of a profile JSON file"
            )
    if not path.is_file():
        raise EndoservoError(f"profile file {str(path)!r} does not exist")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EndoservoError(f"profile file {str(path)!r} is not valid JSON: {exc}") from None
    if not isinstance(data, dict) or "plant" not in data:
        raise EndoservoError(f"profile file {str(path)!r} has no 'plant' section")
    fit = data.get("fit", {})
    if not isinstance(fit, dict):
        raise EndoservoError(
            f"profile file {str(path)!r}: 'fit' is a {type(fit).__name__}; valid: a JSON object"
        )
    return Profile(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        plant=plant_config_from_dict(data["plant"]),
        fit=dict(fit),
    )


def save_profile(path: str | Path, profile: Profile) -> Path:
    """Write a profile JSON file atomically."""
    return write_json_atomic(path, profile.to_dict())
