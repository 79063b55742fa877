"""The preview-inversion oracle: it keeps its limit, does not leak look-aheads, and tracks."""

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.experiments.bounds import preview_inversion
from endoservo.experiments.metrics import hysteresis_size_deg
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant

CONFIG = load_profile("paper").plant
# Slow enough for the joints to follow (peak 63 °/s), short enough for a unit test.
TRAJ = SineTrajectory(
    amplitude_deg=(20.0, 20.0), offset_deg=(20.0, 0.0), frequency_hz=0.5, periods=2
)


@pytest.fixture(scope="module")
def limited():
    plant = TendonSheathPlant(CONFIG, 180.0)
    return plant, preview_inversion(plant, TRAJ, horizon_ticks=40, lead_limit_deg=10.0)


def test_commands_keep_the_lead_limit_and_replay_exactly(limited):
    _, res = limited
    lead = np.abs(res.theta_cmd_deg - res.theta_d_deg)
    assert lead.max() <= 10.0 + 1e-9
    assert lead.max() > 9.0  # the limit is active at 180°, or this test shows nothing
    # The look-aheads were all undone: replaying the applied commands on a fresh plant
    # gives the same joint trajectory.
    replay = TendonSheathPlant(CONFIG, 180.0).simulate(res.theta_cmd_deg).theta_deg
    np.testing.assert_array_equal(replay, res.theta_deg)


def test_inversion_beats_open_loop_and_the_limit_binds(limited):
    plant, res = limited
    mask = res.t_s > TRAJ.period_s
    open_loop = TendonSheathPlant(CONFIG, 180.0).simulate(res.theta_d_deg).theta_deg
    wider = preview_inversion(plant, TRAJ, horizon_ticks=40, lead_limit_deg=20.0)
    for j in range(2):
        none = hysteresis_size_deg(res.theta_d_deg[:, j], open_loop[:, j], mask)
        lim = hysteresis_size_deg(res.theta_d_deg[:, j], res.theta_deg[:, j], mask)
        wide = hysteresis_size_deg(wider.theta_d_deg[:, j], wider.theta_deg[:, j], mask)
        # Open loop leaves about 25° at 180°; the inversion 6-8° at the 10° limit and
        # about 4° at 20°.
        assert lim < 0.35 * none, (j, lim, none)
        assert wide < 0.8 * lim, (j, wide, lim)
    # With a 20° limit the inversion leads by more than 10°: the 10° limit was binding.
    assert np.abs(wider.theta_cmd_deg - wider.theta_d_deg).max() > 10.0
    rows = res.metrics(mask)
    assert [r["joint"] for r in rows] == [1, 2]
    assert max(r["max_abs_lead_deg"] for r in rows) <= 10.0 + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon_ticks": 0}, r"horizon_ticks=0 is out of range"),
        ({"lead_limit_deg": -1.0}, r"lead_limit_deg=-1.0 is out of range"),
        ({"gain": float("nan")}, r"gain=nan is not finite"),
        ({"max_iterations": 2.5}, r"max_iterations=2.5 is not an integer"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(EndoservoError, match=match):
        preview_inversion(TendonSheathPlant(CONFIG, 0.0), TRAJ, **kwargs)


def test_needs_a_plant_that_can_snapshot():
    with pytest.raises(EndoservoError, match=r"not a TendonSheathPlant"):
        preview_inversion(object(), TRAJ)  # type: ignore[arg-type]
