"""The preview-inversion oracle: it keeps its limit, does not leak look-aheads, and tracks."""

from types import SimpleNamespace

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


class _Ideal(TendonSheathPlant):
    """θ = θ_c at every tick: f = 0 tracks exactly, so the inversion must keep f at 0."""

    n_joints = 2
    dt_s = 0.001

    def __init__(self) -> None:  # no physics to build
        self._theta = np.zeros(2)

    def reset(self) -> None:
        self._theta = np.zeros(2)

    def snapshot(self):
        return self._theta.copy()

    def restore(self, state) -> None:
        self._theta = state.copy()

    def step(self, cmd):
        self._theta = np.array(cmd, float)
        return SimpleNamespace(theta_deg=self._theta.copy())

    def simulate(self, cmds):
        cmds = np.array(cmds, float)
        self._theta = cmds[-1].copy()
        return SimpleNamespace(theta_deg=cmds)


@pytest.mark.parametrize("horizon", [1, 10, 100])
def test_on_a_plant_that_follows_its_command_the_inversion_adds_nothing(horizon):
    """The look-ahead's last command is θ_d at the horizon's last tick, and that is the
    angle it must reach: aiming at the tick after it would lead the joint by one tick."""
    t = 0.001 * np.arange(1, 301)
    theta_d = np.column_stack([20 * np.sin(4 * np.pi * t), 20 * np.cos(4 * np.pi * t)])
    res = preview_inversion(_Ideal(), (t, theta_d), horizon_ticks=horizon, lead_limit_deg=15.0,
                            gain=1.0, max_iterations=50, tolerance_deg=1e-9)  # fmt: skip
    np.testing.assert_allclose(res.theta_cmd_deg, theta_d, atol=1e-9)
    np.testing.assert_allclose(res.theta_deg, theta_d, atol=1e-9)
