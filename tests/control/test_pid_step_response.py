"""The 1 kHz PID closed around a pure-gain plant θ = g·θ_c, against its analytic solution.

With θ_d = r from tick 0, f_0 = 0, the encoder delivering θ[k] at tick k and the update
acting from tick k + 1, the error e_k = r − θ[k] obeys (no derivative, no saturation)

    e_{k+1} = a·e_k + b·e_{k−1},  a = 1 − g(Kp + Ki·dt),  b = g·Kp,  e_{−1} = 0, e_0 = r(1 − g)

so e_k = α·λ1^k + β·λ2^k with λ1,2 the roots of λ² − aλ − b = 0.
"""

from __future__ import annotations

import numpy as np

from endoservo.control import JointLimits, PIDConfig
from endoservo.experiments.closed_loop import ClosedLoopConfig, run_closed_loop
from endoservo.plant.tsm import PlantReading, PlantTrajectory

#: Agreement of the simulated and the analytic response (deg).
ATOL_DEG = 1e-9


class GainPlant:
    """θ = g·θ_c, instantaneous, with an ideal encoder; the Plant protocol."""

    def __init__(self, gain: float, n_joints: int = 2, dt_s: float = 0.001) -> None:
        self.gain, self._n, self._dt = gain, n_joints, dt_s
        self.theta_deg = np.zeros(n_joints)

    @property
    def n_joints(self) -> int:
        return self._n

    @property
    def dt_s(self) -> float:
        return self._dt

    def reset(self) -> None:
        self.theta_deg = np.zeros(self._n)

    def step(self, theta_cmd_deg):
        old = self.theta_deg
        self.theta_deg = self.gain * np.asarray(theta_cmd_deg, dtype=float)
        vel = (self.theta_deg - old) / self._dt
        return PlantReading(self.theta_deg, self.theta_deg.copy(), vel, np.zeros((self._n, 2)))

    def simulate(self, theta_cmd_deg) -> PlantTrajectory:  # pragma: no cover - protocol only
        raise NotImplementedError


def analytic_error(r: float, g: float, kp: float, ki: float, dt: float, n: int) -> np.ndarray:
    a, b = 1 - g * (kp + ki * dt), g * kp
    l1, l2 = np.roots([1.0, -a, -b])
    e0, e1 = r * (1 - g), a * r * (1 - g)
    beta = (e1 - l1 * e0) / (l2 - l1)
    alpha = e0 - beta
    k = np.arange(n)
    return np.real(alpha * l1**k + beta * l2**k)


def test_step_response_matches_the_discrete_closed_form():
    g, r, kp, ki, n = 0.5, np.array([10.0, -6.0]), 0.4, 50.0, 1500
    plant = GainPlant(g)
    pid = PIDConfig(kp=(kp, kp), ki=(ki, ki), kd=(0.0, 0.0), limit_deg=(80.0, 80.0),
                    joint_limits=JointLimits())  # fmt: skip
    cfg = ClosedLoopConfig(compensator="encoder-pid-1khz", encoder_pid_1khz=pid)
    t = 0.001 * np.arange(1, n + 1)
    res = run_closed_loop(plant, (t, np.tile(r, (n, 1))), cfg)
    for j in range(2):
        e = analytic_error(r[j], g, kp, ki, 0.001, n)
        np.testing.assert_allclose(r[j] - res.theta_deg[:, j], e, atol=ATOL_DEG * abs(r[j]))
    # and it converges: θ → r, f → r(1 − g)/g
    np.testing.assert_allclose(res.theta_deg[-1], r, atol=1e-6)
    np.testing.assert_allclose(res.correction_deg[-1], r * (1 - g) / g, atol=1e-5)
    assert res.updates_accepted == n


def test_pure_integral_step_response_is_geometric():
    g, r, ki, n = 2.0, 4.0, 100.0, 200
    plant = GainPlant(g, n_joints=1)
    pid = PIDConfig(kp=(0.0,), ki=(ki,), kd=(0.0,), limit_deg=(50.0,),
                    joint_limits=JointLimits(low_deg=(-90.0,), high_deg=(90.0,)))  # fmt: skip
    cfg = ClosedLoopConfig(compensator="encoder-pid-1khz", encoder_pid_1khz=pid)
    t = 0.001 * np.arange(1, n + 1)
    res = run_closed_loop(plant, (t, np.full((n, 1), r)), cfg)
    e = r * (1 - g) * (1 - g * ki * 0.001) ** np.arange(n)
    np.testing.assert_allclose(r - res.theta_deg[:, 0], e, atol=1e-12)
