"""Loop-config files: a JSON object over ClosedLoopConfig's defaults (``--loop-config``)."""

from __future__ import annotations

import dataclasses
import json

import pytest

from endoservo.control import FeedForwardConfig, JointLimits, PIDConfig
from endoservo.errors import EndoservoError
from endoservo.experiments.closed_loop import (
    ENCODER_1KHZ_PID,
    ClosedLoopConfig,
    closed_loop_config_from_dict,
    load_loop_config,
)
from endoservo.plant.config import config_to_dict


def test_every_field_round_trips_through_json():
    limits = JointLimits(low_deg=(-60.0, -70.0), high_deg=(60.0, 70.0))
    cfg = ClosedLoopConfig(
        compensator="encoder-pid-30hz",
        pid=PIDConfig(kp=(0.5, 0.7), ki=(10.0, 12.0), limit_deg=(15.0, 25.0), joint_limits=limits),
        encoder_pid=PIDConfig(kp=(1.0, 2.0), anti_windup="back-calculation"),
        encoder_pid_1khz=PIDConfig(kp=(5.0, 5.0), max_joint_speed_deg_s=None),
        feedforward=FeedForwardConfig(identification_periods=4, joint_limits=limits),
        vision_rate_hz=25.0,
        latency_s=None,
        frame_drop_probability=0.1,
        seed=3,
    )
    text = json.dumps(config_to_dict(cfg))  # tuples become lists, None null
    assert closed_loop_config_from_dict(json.loads(text)) == cfg


def test_keys_override_the_defaults_and_nested_objects_override_in_part():
    cfg = closed_loop_config_from_dict(
        {
            "latency_s": 0.02,
            "pid": {"limit_deg": [15, 25]},
            "encoder_pid": {"ki": [5, 5]},
            "encoder_pid_1khz": {"kp": [1, 1]},
        }
    )
    default = ClosedLoopConfig()
    assert cfg.latency_s == 0.02 and cfg.vision_rate_hz == default.vision_rate_hz
    assert cfg.pid == dataclasses.replace(default.pid, limit_deg=(15.0, 25.0))
    # encoder_pid defaults to None: its keys go over PIDConfig's defaults
    assert cfg.encoder_pid == PIDConfig(ki=(5.0, 5.0))
    # encoder_pid_1khz has its own default gains, which the file overrides in part
    assert cfg.encoder_pid_1khz == dataclasses.replace(ENCODER_1KHZ_PID, kp=(1.0, 1.0))
    assert closed_loop_config_from_dict({}) == default


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"vision_hz": 30}, r"the loop config has unknown keys \['vision_hz'\]; valid: .*"),
        ({"pid": {"kq": [1, 1]}}, r"pid has unknown keys \['kq'\]; valid: kp, ki"),
        ({"pid": {"limit_deg": [15, "x"]}}, r"pid: limit_deg=\(15, 'x'\) must be a tuple"),
        ({"pid": {"limit_deg": "15"}}, r"pid: limit_deg='15' must be a tuple"),
        ({"pid": {"kp": [0.3, -1]}}, r"pid: kp=-1.* is out of range"),
        ({"pid": 3}, r"pid must be a JSON object, got int"),
        (
            {"pid": {"joint_limits": {"low_deg": [0, 0], "high_deg": [0, 1]}}},
            r"pid.joint_limits: low_deg=0 >= high_deg=0",
        ),
        ({"feedforward": {"identification_periods": 1}}, r"feedforward: identification_periods"),
        ({"vision_rate_hz": "fast"}, r"vision_rate_hz='fast' is not a number"),
        ({"latency_s": 0.5}, r"latency_s=0.5 is out of range"),
        # the camera runs for the encoder baselines too: its rate and latency are checked
        ({"compensator": "encoder-pid-30hz", "latency_s": 0.5}, r"latency_s=0.5 is out of range"),
        ({"compensator": "encoder-pid-1khz", "latency_s": -3.0}, r"latency_s=-3.0 is out of"),
        ({"observe_vision": "no"}, r"observe_vision='no' is not a bool"),
        # Numbers written as strings or booleans are refused at load, not mid-run.
        ({"frame_drop_probability": "0.5"}, r"frame_drop_probability='0.5' is not a number"),
        ({"vision_rate_hz": "30"}, r"vision_rate_hz='30' is not a number"),
        ({"pid": {"min_confidence": "0.5"}}, r"pid: min_confidence='0.5' is not a number"),
        ({"pid": {"min_confidence": True}}, r"pid: min_confidence=True is not a number"),
        ({"pid": {"kp": [0.3, True]}}, r"pid: kp=\(0.3, True\) must be a tuple with one number"),
        # an int too large for a float (JSON writes all its digits): named, no traceback
        ({"pid": {"limit_deg": [10**400, 15]}}, r"pid: limit_deg=.* too large for a float"),
        ({"pid": {"joint_limits": {"low_deg": [-(10**400), 0]}}}, r"low_deg=.* too large"),
        ({"pid": {"between_frames": "tick"}}, r"pid: between_frames='tick' is unknown"),
        # a boolean latency was read as 0 s by `latency_s or 0.0`
        ({"latency_s": False}, r"latency_s=False is not a number"),
        ({"adaptive_ff": {"adaptation_rate_per_s": "1"}}, r"adaptation_rate_per_s='1' is not a"),
    ],
)
def test_bad_keys_and_values_are_named(data, match):
    with pytest.raises(EndoservoError, match=match):
        closed_loop_config_from_dict(data)


def test_load_reads_a_file_or_a_run_config(tmp_path):
    plain = tmp_path / "loop.json"
    plain.write_text(json.dumps({"pid": {"ki": [30, 30]}}))
    assert load_loop_config(plain).pid.ki == (30.0, 30.0)
    run_config = tmp_path / "config.json"  # what endoservo run writes
    run_config.write_text(json.dumps({"preset": {}, "closed_loop": {"latency_s": None}}))
    assert load_loop_config(run_config).latency_s is None


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (None, r"does not exist; expected a loop-config JSON file"),
        ("{oops", r"the loop config is not valid JSON"),
        ("[1, 2]", r"the loop config is not a JSON object"),
        (
            '{"closed_loop": {"pid": {"ki": [1]}}}',
            r"loop.json: closed_loop.pid: ki=\(1,\) has 1 values; valid: as many as kp, "
            r"which has 2",
        ),
    ],
)
def test_load_errors_name_the_file(tmp_path, content, match):
    path = tmp_path / "loop.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(EndoservoError, match=match):
        load_loop_config(path)


def test_check_plant_names_a_control_rate_that_is_not_the_plants():
    ClosedLoopConfig().check_plant(2, 0.001)
    with pytest.raises(EndoservoError, match=r"control_rate_hz=500 does not match .*0.001 s"):
        ClosedLoopConfig(control_rate_hz=500.0).check_plant(2, 0.001)


def test_check_joints_names_the_gains_of_another_plant():
    ClosedLoopConfig().check_joints(2)
    one = PIDConfig(kp=(1.0,), ki=(1.0,), kd=(0.0,), limit_deg=(15.0,))
    with pytest.raises(EndoservoError, match=r"encoder_pid is set for 1 joint\(s\) but the pl"):
        ClosedLoopConfig(encoder_pid=one).check_joints(2)
    with pytest.raises(EndoservoError, match=r"^pid is set for 2 joint\(s\) but the plant has 1"):
        ClosedLoopConfig(encoder_pid=one, encoder_pid_1khz=one).check_joints(1)
    limits = JointLimits(low_deg=(-10.0,), high_deg=(10.0,))
    with pytest.raises(EndoservoError, match=r"feedforward.joint_limits is set for 1 joint"):
        ClosedLoopConfig(feedforward=FeedForwardConfig(joint_limits=limits)).check_joints(2)


def test_checked_loop_config_names_the_file_as_its_caller_calls_it(tmp_path):
    """The command's error names its option; a script's names the parameter."""
    from endoservo.experiments.closed_loop import checked_loop_config

    path = tmp_path / "loop.json"
    path.write_text(json.dumps({"control_rate_hz": 500.0}))  # the plant runs at 1 kHz
    with pytest.raises(EndoservoError, match=rf"^--loop-config={path}: .*control"):
        checked_loop_config(path, 2, 0.001, name="--loop-config")
    with pytest.raises(EndoservoError, match=rf"^loop_config={path}: "):
        checked_loop_config(path, 2, 0.001)
    three = {"kp": [0.3] * 3, "ki": [22.0] * 3, "kd": [0.0] * 3, "limit_deg": [15.0] * 3}
    path.write_text(json.dumps({"pid": three}))  # gains for three joints
    with pytest.raises(EndoservoError, match=r"pid is set for 3 joint\(s\)"):
        checked_loop_config(path, 2, 0.001)
    # the command, not the file, chooses the compensator and the seed
    path.write_text(json.dumps({"compensator": "none", "seed": 4, "vision_rate_hz": 25.0}))
    cfg = checked_loop_config(path, 2, 0.001)
    assert (cfg.compensator, cfg.seed, cfg.vision_rate_hz) == ("vision-pid", 0, 25.0)
    with pytest.raises(EndoservoError, match=r"n_joints=3; valid: 2"):
        checked_loop_config(None, 3, 0.001)
