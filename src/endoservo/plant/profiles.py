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

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from endoservo.errors import EndoservoError
from endoservo.io import read_json, write_json_atomic
from endoservo.plant.config import PlantConfig, config_to_dict, plant_config_from_dict

BUILTIN_PROFILES = ("paper", "recorded")
DEFAULT_PROFILE = "paper"
#: The keys a profile JSON file may hold at its top level.
PROFILE_KEYS = ("name", "description", "plant", "fit")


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

    The file is UTF-8 (a byte-order mark is accepted) and holds one JSON object whose
    keys are among :data:`PROFILE_KEYS`; only ``plant`` is required.

    Raises
    ------
    EndoservoError
        For an unknown name, a path that is missing, a directory or unreadable, invalid
        JSON (a duplicate key included), an unknown key or an invalid config. Every message
        about a file names it.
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
    where = f"profile file {str(path)!r}"
    data = read_json(path, "profile", "expected the path of a profile JSON file")
    if "plant" not in data:
        raise EndoservoError(f"{where} has no 'plant' section")
    unknown = sorted(set(data) - set(PROFILE_KEYS))
    if unknown:
        raise EndoservoError(
            f"{where} has unknown key(s) {unknown}; valid: {', '.join(PROFILE_KEYS)}"
        )
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise EndoservoError(
                f"{where}: {key!r} is a {type(data[key]).__name__}; valid: a JSON string"
            )
    fit = data.get("fit", {})
    if not isinstance(fit, dict):
        raise EndoservoError(f"{where}: 'fit' is a {type(fit).__name__}; valid: a JSON object")
    try:
        plant = plant_config_from_dict(data["plant"])
    except EndoservoError as exc:
        raise EndoservoError(f"{where}: {exc}") from None
    except TypeError as exc:  # a value of a type no validator names
        raise EndoservoError(
            f"{where}: its 'plant' section is invalid ({exc}); valid: the fields of a "
            "PlantConfig, with finite numbers"
        ) from None
    return Profile(
        name=data.get("name", path.stem),
        description=data.get("description", ""),
        plant=plant,
        fit=dict(fit),
    )


def save_profile(path: str | Path, profile: Profile) -> Path:
    """Write a profile JSON file atomically."""
    return write_json_atomic(path, profile.to_dict())
