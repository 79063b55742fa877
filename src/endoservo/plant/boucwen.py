"""The Bouc–Wen hysteresis model: the paper authors' alternative plant and feed-forward model.

.. math::

    \\dot h = A\\dot\\theta_d - \\beta|\\dot\\theta_d||h|^{n-1}h - \\gamma\\dot\\theta_d|h|^n ,
    \\qquad \\theta_{out} = \\alpha\\theta_d - \\beta_s h

with θ in degrees. The defaults are the authors' fit for a 1-DOF ±60° sine at the 0°
configuration. The model has no notion of the sheath's bend: identified at one
configuration, it is wrong at the others, which is the point the paper makes.

Since ḣ is proportional to θ̇_d, the model is integrated in θ_d rather than in time:
dh = [A − (β·sign(dθ_d·h) + γ)|h|^n]·dθ_d, which makes it rate independent (a jump of
the command and a ramp over the same angles give the same h). Each command's change is
cut into :data:`SUBSTEPS` sub-steps, and each of those into pieces integrated by Heun's
method. The equation is stiff for the large exponents the fits produce (n ≈ 8): the
local rate |β·s + γ|·n·|h|^(n−1), with s = sign(dθ_d·h) the direction, is ~16 per degree
just after a reversal from saturation (unloading, |γ − β|), where a plain explicit step of
a few degrees overshoots and diverges. So a piece is kept below :data:`MAX_STIFF_STEP` /
rate in θ_d and :data:`MAX_H_STEP` in h (at a bound on the slope). Both use the
direction's own coefficient, except for a piece that may pass h = 0 and end in the other
direction, which is bounded by both (|β| + |γ|): that bound for every piece made the
pieces of a model with β ≈ −γ (a fit's wandering) thousands of times too short while
loading, so that one fit ran for hours. While loading h is
held at the saturation h* = (A/(β + γ))^(1/n), which the exact solution approaches and
never crosses. A model that does not saturate may diverge; its h is then inf or NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, check_finite, check_int, check_range
from endoservo.plant.config import EncoderConfig
from endoservo.plant.tsm import PlantReading, PlantTrajectory, check_commands

FloatArray = NDArray[np.float64]

#: Sub-steps of the θ_d-integration per control step (at least; more where stiff).
SUBSTEPS = 4
#: Largest (local rate × step) of one piece: explicit steps are stable below 2.
MAX_STIFF_STEP = 0.5
#: Largest change of h in one piece, relative to max(|h|, 1).
MAX_H_STEP = 0.02


@dataclass(frozen=True, kw_only=True)
class BoucWenParams:
    """Bouc–Wen parameters (θ in degrees). Defaults: the authors' fit, ±60° sine at 0°."""

    a: float = 0.3925
    beta: float = 0.4624
    gamma: float = -0.3181
    n: float = 8.4292
    alpha: float = 1.0722
    beta_s: float = 14.2741

    def __post_init__(self) -> None:
        for name in ("a", "beta", "gamma", "alpha", "beta_s"):
            check_finite(name, getattr(self, name))
        check_range("n", self.n, 0.5, 50.0)

    def as_array(self) -> FloatArray:
        """(a, beta, gamma, n, alpha, beta_s) as a float array."""
        return np.array([self.a, self.beta, self.gamma, self.n, self.alpha, self.beta_s])


@njit(cache=True)
def _slope(h: float, d: float, a: float, beta: float, gamma: float, n: float) -> float:
    """dh/dθ_d at ``h`` for a step ``d`` of θ_d."""
    s = 1.0 if d * h > 0.0 else (-1.0 if d * h < 0.0 else 0.0)
    return a - (beta * s + gamma) * abs(h) ** n


@njit(cache=True)
def _piece(left: float, ah: float, a: float, c: float, n: float) -> float:
    """The longest piece (deg of θ_d, at most ``left``) from |h| = ``ah`` that keeps the
    local rate c·n·|h|^(n−1) × piece below :data:`MAX_STIFF_STEP` and the change of h,
    bounded by (|A| + c·|h|^n) × piece, below :data:`MAX_H_STEP`·max(|h|, 1)."""
    piece = left
    rate = c * n * ah ** (n - 1.0) if ah > 0.0 else 0.0  # |∂(dh/dθ_d)/∂h|
    if rate * piece > MAX_STIFF_STEP:
        piece = MAX_STIFF_STEP / rate
    slope = abs(a) + c * ah**n  # bounds |dh/dθ_d| in this direction
    if slope * piece > MAX_H_STEP * max(ah, 1.0):
        piece = MAX_H_STEP * max(ah, 1.0) / slope
    return piece


@njit(cache=True)
def _integrate(
    theta_d: np.ndarray, h0: float, theta0: float, p: np.ndarray, out_h: np.ndarray
) -> int:
    """Integrate h along ``theta_d`` from (``theta0``, ``h0``) into ``out_h``, with the
    parameters ``p`` (:meth:`BoucWenParams.as_array`); return the number of pieces it took
    (the work done, which the tests bound)."""
    a, beta, gamma, n = p[0], p[1], p[2], p[3]
    pieces = 0
    # Loading (dθ_d·h > 0) saturates at h* where dh/dθ_d = 0, if β + γ > 0 and A > 0; the
    # exact solution approaches h* and never crosses it.
    h_sat = (a / (beta + gamma)) ** (1.0 / n) if beta + gamma > 0.0 and a > 0.0 else np.inf
    h = h0
    prev = theta0
    for t in range(theta_d.shape[0]):
        step = (theta_d[t] - prev) / SUBSTEPS
        for _ in range(SUBSTEPS):
            left = step  # what remains of this sub-step, cut where the equation is stiff
            while left != 0.0:
                ah = abs(h)
                if not ah < np.inf:
                    break  # diverged (a model that does not saturate): stays inf/NaN
                loading = left * h > 0.0
                if loading and ah >= h_sat * (1.0 - 1e-12):
                    h = h_sat if h > 0.0 else -h_sat  # saturated for the rest of the sub-step
                    break
                # this direction's coefficient: β + γ loading, γ − β unloading, γ at h = 0
                c = (beta if loading else (-beta if left * h < 0.0 else 0.0)) + gamma
                piece = _piece(abs(left), ah, a, abs(c), n)
                if not loading and (abs(a) + abs(c) * ah**n) * piece >= ah:
                    # it may pass h = 0 and end loading: bound it by both directions
                    piece = _piece(abs(left), ah, a, abs(beta) + abs(gamma), n)
                d = left if piece >= abs(left) else (piece if left > 0.0 else -piece)
                if left - d == left:
                    h = np.nan  # the step no longer moves θ_d: diverged
                    break
                # Heun's method: an Euler predictor, then the mean of both slopes
                k1 = _slope(h, d, a, beta, gamma, n)
                k2 = _slope(h + k1 * d, d, a, beta, gamma, n)
                h += 0.5 * (k1 + k2) * d
                if d * h > 0.0 and abs(h) > h_sat:  # ended loading (maybe after h = 0)
                    h = h_sat if h > 0.0 else -h_sat
                left -= d
                pieces += 1
        prev = theta_d[t]
        out_h[t] = h
    return pieces


def bouc_wen_response(
    theta_d_deg: FloatArray, params: BoucWenParams, h0: float = 0.0, theta0_deg: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Output angle and hysteretic state for a desired-angle sequence (T,), deg.

    Returns
    -------
    theta_out_deg, h
        The model's output (T,), deg, and its internal state (T,).
    """
    th = np.ascontiguousarray(theta_d_deg, dtype=np.float64)
    h = np.empty_like(th)
    p = params.as_array()
    _integrate(th, h0, theta0_deg, p, h)
    return params.alpha * th - params.beta_s * h, h


class BoucWenPlant:
    """A plant whose joints follow the Bouc–Wen model, behind the :class:`Plant` protocol.

    Parameters
    ----------
    params
        Model parameters, shared by all joints.
    n_joints
        Number of joints.
    dt_s
        Control period (s).
    encoder
        The joint encoder.
    """

    def __init__(
        self,
        params: BoucWenParams | None = None,
        *,
        n_joints: int = 2,
        dt_s: float = 0.001,
        encoder: EncoderConfig | None = None,
    ) -> None:
        self.params = params or BoucWenParams()
        if not isinstance(self.params, BoucWenParams):
            raise EndoservoError(f"params is a {type(params).__name__}; expected BoucWenParams")
        self._n_joints = check_int("n_joints", n_joints, 1, 2)
        self._dt_s = check_range("dt_s", dt_s, 1e-5, 0.05, " s")
        self.encoder = encoder or EncoderConfig()
        self._h = np.zeros(n_joints)
        self._theta_d = np.zeros(n_joints)
        self._theta = np.zeros(n_joints)

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self._n_joints

    @property
    def dt_s(self) -> float:
        """Control period (s)."""
        return self._dt_s

    def reset(self) -> None:
        """Zero the hysteretic state and the joints."""
        self._h[:] = 0.0
        self._theta_d[:] = 0.0
        self._theta[:] = 0.0

    def _advance(self, cmd: FloatArray) -> FloatArray:
        out = np.empty_like(cmd)
        if cmd.shape[0] == 0:
            return out
        for j in range(self.n_joints):
            col = np.ascontiguousarray(cmd[:, j])
            theta, h = bouc_wen_response(col, self.params, self._h[j], self._theta_d[j])
            out[:, j] = theta
            self._h[j] = h[-1]
            self._theta_d[j] = col[-1]
        return out

    def step(self, theta_cmd_deg: FloatArray) -> PlantReading:
        """Apply joint commands (J,), deg, for one period."""
        cmd = check_commands(theta_cmd_deg, self.n_joints, trajectory=False)
        old = self._theta.copy()
        self._theta = self._advance(cmd[None, :])[0]
        return PlantReading(
            theta_deg=self._theta.copy(),
            encoder_deg=self.encoder.quantise_deg(self._theta),
            theta_vel_deg_s=(self._theta - old) / self.dt_s,
            motor_deg=np.full((self.n_joints, 2), np.nan),
        )

    def simulate(self, theta_cmd_deg: FloatArray) -> PlantTrajectory:
        """Apply a command trajectory (T, J), deg."""
        cmd = check_commands(theta_cmd_deg, self.n_joints, trajectory=True)
        theta = self._advance(cmd)
        if cmd.shape[0]:
            self._theta = theta[-1].copy()
        nan = np.full((cmd.shape[0], self.n_joints, 2), np.nan)
        return PlantTrajectory(
            t_s=self.dt_s * np.arange(1, cmd.shape[0] + 1),
            theta_cmd_deg=cmd,
            theta_deg=theta,
            encoder_deg=self.encoder.quantise_deg(theta),
            motor_deg=nan,
            tension_n=nan.copy(),
        )
