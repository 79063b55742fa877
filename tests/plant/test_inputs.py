"""Bad input gets a clear error naming the parameter, the value and what is valid."""

import dataclasses
import itertools
import json

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.plant.config import (
    EncoderConfig,
    MotorConfig,
    PlantConfig,
    TendonSheathParams,
    plant_config_from_dict,
)
from endoservo.plant.profiles import load_profile
from endoservo.plant.recordings import (
    MAX_DURATION_S,
    Recording,
    load_recording,
    resample_command,
)
from endoservo.plant.tsm import TendonSheathPlant


@pytest.mark.parametrize("bend", [-10.0, 800.0, float("nan"), float("inf")])
def test_bad_bend_rejected(bend):
    with pytest.raises(EndoservoError, match=r"sheath_bend_deg=.* (out of range|not finite)"):
        TendonSheathPlant(PlantConfig(), bend)


def test_continuous_bends_accepted_and_friction_grows_with_them():
    """Bends between and beyond the paper's four are accepted; more bend, more lost motion."""
    config = load_profile("paper").plant
    t_s = np.arange(0.0, 5.0, config.dt_s)
    cmd = np.repeat(30.0 * np.sin(2 * np.pi * 0.4 * t_s)[:, None], 2, axis=1)
    swings = []
    for bend in (0.0, 45.0, 135.0, 360.0):
        plant = TendonSheathPlant(config, bend)
        assert plant.sheath_bend_deg == bend
        theta = plant.simulate(cmd).theta_deg[len(t_s) // 2 :, 0]
        swings.append(theta.max() - theta.min())
    # The capstan friction rises with the total bend, so the joint sweeps less of the
    # same 60° command at every larger bend.
    assert all(a > b for a, b in itertools.pairwise(swings))
    assert swings[0] < 60.0


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("friction_coefficient", -0.1, r"friction_coefficient=-0.1 is out of range; valid: 0 to 2"),
        ("tendon_ea_n", float("nan"), r"tendon_ea_n=nan is not finite"),
        ("pretension_n", 0.0, r"pretension_n=0.0 N is out of range; valid: 0.001 N to 1000 N"),
        ("backbone_stiffness_nmm_per_rad", -1.0, r"backbone_stiffness_nmm_per_rad=-1.0"),
        ("n_elements", 1, r"n_elements=1 is out of range"),
        ("routing_bend_deg", float("inf"), r"routing_bend_deg=inf is not finite"),
        # typos in a profile, which simulated a joint that never moved
        ("tendon_ea_n", 1e-300, r"tendon_ea_n=1e-300 N is out of range; valid: 1 N to 1e\+08"),
        ("tendon_length_mm", 1e300, r"tendon_length_mm=1e\+300 mm is out of range"),
        ("joint_damping_nmms_per_rad", 1e300, r"valid: a finite value >= 0 and <= 1e\+06"),
        ("friction_coefficient", 10**400, r"friction_coefficient=1000.* is not finite"),
    ],
)
def test_bad_physical_parameters_rejected(field, value, match):
    with pytest.raises(EndoservoError, match=match):
        TendonSheathParams(**{field: value})


@pytest.mark.parametrize(
    ("cls", "field", "value", "match"),
    [
        (MotorConfig, "max_speed_deg_s", 1e300, r"max_speed_deg_s=1e\+300 is out of range"),
        (MotorConfig, "time_constant_s", 1e300, r"time_constant_s=1e\+300 is out of range"),
        (MotorConfig, "counts_per_rev", 10**12, r"counts_per_rev=1000000000000 is out of"),
        (EncoderConfig, "counts_per_rev", 2**24 + 1, r"counts_per_rev=16777217 is out of"),
    ],
)
def test_implausible_motor_and_encoder_settings_rejected(cls, field, value, match):
    with pytest.raises(EndoservoError, match=match):
        cls(**{field: value})


def test_bad_commands_rejected():
    plant = TendonSheathPlant(PlantConfig(), 0.0)
    with pytest.raises(EndoservoError, match="NaN or infinity"):
        plant.step(np.array([np.nan, 0.0]))
    with pytest.raises(EndoservoError, match=r"theta_cmd_deg=95 is out of range; valid: -90 to 90"):
        plant.step(np.array([95.0, 0.0]))
    with pytest.raises(EndoservoError, match=r"expected \(J,\) with J=2"):
        plant.step(np.array([1.0, 2.0, 3.0]))


def test_unknown_profile_rejected():
    with pytest.raises(EndoservoError, match=r"profile='nope' is unknown; valid: paper, recorded"):
        load_profile("nope")


def test_corrupt_profile_file_rejected(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(EndoservoError, match="is not valid JSON"):
        load_profile(bad)
    bad.write_text(json.dumps({"plant": {"tendon": {"mu": 1}}}))
    with pytest.raises(EndoservoError, match=r"unknown keys \['mu'\]"):
        load_profile(bad)


def test_config_round_trip():
    from endoservo.plant.config import config_to_dict

    cfg = load_profile("recorded").plant
    assert plant_config_from_dict(config_to_dict(cfg)) == cfg


def write(tmp_path, text, name="rec.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD_ROWS = "".join(f"{0.025 * i:.3f},{i:.1f},{0.5 * i:.2f}\n" for i in range(12))


def test_recording_minimal_format_and_dedup(tmp_path):
    dup = "t_s,desired_deg,desired_vel_deg_s,measured_deg,aux_1\n" + "".join(
        f"{0.025 * i:.3f},{i:.1f},0,{0.5 * i:.2f},1\n" * 4 for i in range(12)
    )
    rec = load_recording(write(tmp_path, dup))
    assert len(rec.t_s) == 12
    np.testing.assert_allclose(rec.measured_deg, 0.5 * np.arange(12))
    rec2 = load_recording(write(tmp_path, "t_s,desired_deg,measured_deg\n" + GOOD_ROWS, "b.csv"))
    np.testing.assert_allclose(rec2.desired_deg, np.arange(12.0))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("t_s,desired_deg\n0,1\n", r"lacks column\(s\) \['measured_deg'\]"),
        (
            "t_s,desired_deg,measured_deg\n0,abc,1\n",
            r"line 2, column 'desired_deg': 'abc' is not a number",
        ),
        # line numbers are the file's, blank lines included; "nan,nan,nan" is not blank
        ("t_s,desired_deg,measured_deg\n0,1,1\n\n1,abc,1\n", r"line 4, column 'desired_deg'"),
        ("t_s,desired_deg,measured_deg\n0,1,1\n\nnan,nan,nan\n", r"line 4: NaN or infinity"),
        ("t_s,desired_deg,measured_deg\n0,1,1\n\n1,1,1\n0.5,1,1\n", r"line 5: t_s decreases"),
        ("t_s,desired_deg,measured_deg\n0,1,nan\n", r"NaN or infinity"),
        ("t_s,desired_deg,measured_deg\n0,1,1\n1,1,1\n0.5,1,1\n", r"t_s decreases"),
        ("t_s,desired_deg,measured_deg\n0,1,1\n", r"valid: at least 10"),
        # a header alone, or only blank rows, failed with an IndexError
        ("t_s,desired_deg,measured_deg\n", r"'rec.csv' has 0 distinct samples; valid: at least"),
        ("t_s,desired_deg,measured_deg\n\n,,\n", r"has 0 distinct samples"),
        (
            "t_s,desired_deg,measured_deg\n" + GOOD_ROWS.replace("11.0,", "120.0,"),
            r"'rec.csv', line 13: desired_deg reaches 120; valid: -90 to 90 deg",
        ),
        # a measured angle no joint reaches (it made `plant predict` write an infinite RMSE)
        (
            "t_s,desired_deg,measured_deg\n" + GOOD_ROWS.replace(",5.50", ",1e300"),
            r"'rec.csv', line 13: measured_deg reaches 1e\+300; valid: -180 to 180 deg",
        ),
        (
            "t_s,desired_deg,measured_deg\n" + GOOD_ROWS.replace(",5.50", ",-181"),
            r"line 13: measured_deg reaches -181",
        ),
        ("t_s,desired_deg,measured_deg\n0,1,1\n1,1,1e999\n",
         r"line 3: NaN or infinity in column 'measured_deg'"),
        # 1e6 s would be resampled into 1e9 plant steps (tens of GiB)
        (
            "t_s,desired_deg,measured_deg\n" + GOOD_ROWS + "5000,1,1\n",
            r"'rec.csv' spans 5000 s \(t_s 0 to 5000\); valid: at most 3600 s \(1 h\)",
        ),
    ],
)  # fmt: skip
def test_malformed_recordings_rejected(tmp_path, text, match):
    with pytest.raises(EndoservoError, match=match):
        load_recording(write(tmp_path, text))


def test_recording_with_a_byte_order_mark_and_crlf_accepted(tmp_path):
    text = "\ufefft_s,desired_deg,measured_deg\r\n" + GOOD_ROWS.replace("\n", "\r\n")
    path = tmp_path / "bom.csv"
    path.write_bytes(text.encode("utf-8"))
    rec = load_recording(path)
    np.testing.assert_allclose(rec.desired_deg, np.arange(12.0))
    np.testing.assert_allclose(rec.measured_deg, 0.5 * np.arange(12))


def test_a_recording_at_the_duration_limit_is_accepted(tmp_path):
    rows = GOOD_ROWS + f"{MAX_DURATION_S:g},1,1\n"
    rec = load_recording(write(tmp_path, "t_s,desired_deg,measured_deg\n" + rows))
    assert rec.duration_s == MAX_DURATION_S


def test_resampling_refuses_a_recording_built_in_code_that_is_too_long():
    t = np.linspace(0.0, 5000.0, 10)
    rec = Recording("long", t, np.zeros(10), np.zeros(10))
    with pytest.raises(EndoservoError, match=r"'long' spans 5000 s; valid: at most 3600 s"):
        resample_command(rec, 0.001)


def test_missing_recording_rejected(tmp_path):
    with pytest.raises(EndoservoError, match="does not exist"):
        load_recording(tmp_path / "nope.csv")


def test_restore_rejects_foreign_or_corrupt_state():
    plant = TendonSheathPlant(PlantConfig(), 0.0)
    state = plant.snapshot()
    with pytest.raises(EndoservoError, match=r"state is a dict, not a PlantState"):
        plant.restore({"y": state.y})
    bad_shape = dataclasses.replace(state, motor_deg=np.zeros((3, 2)))
    match = r"state.motor_deg has shape \(3, 2\); expected \(2, 2\)"
    with pytest.raises(EndoservoError, match=match):
        plant.restore(bad_shape)
    nan_y = state.y.copy()
    nan_y[0, 0] = np.nan
    with pytest.raises(EndoservoError, match=r"state.y contains NaN"):
        plant.restore(dataclasses.replace(state, y=nan_y))
    bad_slip = state.slip.copy()
    bad_slip[0, 0] = 3
    with pytest.raises(EndoservoError, match=r"state.slip has values outside"):
        plant.restore(dataclasses.replace(state, slip=bad_slip))
