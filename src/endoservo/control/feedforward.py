"""Baselines that use no measurement: no compensation, and model-based feed-forward.

``NoCompensation``
    θ_c = θ_d: the kinematic feed-forward only (Eq. 1-6 in the plant), the paper's
    "without compensator".
``ModelFeedForward``
    The classical model-based approach the paper improves on: a hysteresis model is
    identified open loop at one sheath configuration (0°) and inverted. The identification
    run is an experiment's (:func:`endoservo.experiments.closed_loop.identify_feedforward`);
    the model is a backlash (play operator) of half-width ε with a gain g and an offset c
    per joint::

        θ = g·(θ_c − ε) + c   on an ascending branch,
        θ = g·(θ_c + ε) + c   on a descending branch,   θ held inside the dead zone.

    Fitting is closed form (:func:`fit_backlash`): linear least squares of θ on
    [θ_c, sign(θ̇_c), 1] over the samples where the output follows the input (both move
    the same way faster than a threshold, and so do their neighbours), which excludes the
    dead zones and their corners. The identification measures θ with the joint encoder,
    as a bench would: its 0.9° steps leave the output's velocity zero between counts, so
    that velocity is a central difference over a window that spans a count at the
    branches' speeds (:attr:`FeedForwardConfig.velocity_window_s`); the quantisation
    error itself averages out in the least squares. The inverse is
    ``θ_c = (θ_d − c)/g + ε·σ(θ̇_d)``, with the smooth sign σ(v) = tanh(v / v_s) (v_s =
    :attr:`FeedForwardConfig.velocity_scale_deg_s`): it switches the ε offset over the
    short time around a reversal where |θ̇_d| < v_s instead of jumping, and is 0 when the
    master holds still (the command then sits mid dead-zone, where the joint does not
    move). θ̇_d is the backward difference of θ_d at the control rate.

    A backlash inverse is exact and always defined; the Bouc–Wen model
    (:func:`endoservo.plant.fit.fit_bouc_wen`) fits the loop shape too but has only an
    implicit inverse, so it is not used here. Identified at 0°, the model under-compensates
    at larger bends (the dead zone grows with the bend): the failure the paper fixes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from endoservo.control.compensator import JointLimits, check_theta_d, clamp_command, per_joint
from endoservo.errors import EndoservoError, check_int, check_positive, check_range
from endoservo.plant.config import check_sheath_bend_deg

FloatArray = NDArray[np.float64]

#: Fewest followed samples per direction that :func:`fit_backlash` accepts.
MIN_BRANCH_SAMPLES = 20
#: Longest output-velocity window :func:`fit_backlash` accepts (s).
MAX_VELOCITY_WINDOW_S = 1.0


def check_joint_limits(joint_limits: object) -> None:
    """Refuse a ``joint_limits`` that is neither a :class:`JointLimits` nor ``None``."""
    if joint_limits is not None and not isinstance(joint_limits, JointLimits):
        raise EndoservoError(
            f"joint_limits={joint_limits!r} is not a JointLimits; valid: JointLimits or None"
        )


class _OpenLoop:
    """What the compensators that use no measurement share: joint limits, f, update().

    Subclasses write θ_c − θ_d of each command into ``self._f`` and clamp their commands
    with ``self._lo``, ``self._hi`` and ``self._last`` (:func:`clamp_command`).
    """

    def __init__(self, n_joints: int, joint_limits: JointLimits | None) -> None:
        check_joint_limits(joint_limits)
        lim = joint_limits or JointLimits.hard(n_joints)
        if lim.n_joints != n_joints:
            raise EndoservoError(
                f"joint_limits has {lim.n_joints} joints; expected {n_joints}, one per joint"
            )
        self._n = n_joints
        self._lo = np.array(lim.low_deg)
        self._hi = np.array(lim.high_deg)
        self._last = np.zeros(n_joints)
        self._f = np.zeros(n_joints)
        self._f_view = self._f.view()
        self._f_view.flags.writeable = False

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self._n

    @property
    def correction_deg(self) -> FloatArray:
        """θ_c − θ_d of the last command (J,), deg (read-only view)."""
        return self._f_view

    def reset(self) -> None:
        """Back to rest at θ_d = 0."""
        self._f[:] = 0.0
        self._last[:] = np.clip(0.0, self._lo, self._hi)

    def update(
        self,
        tick: int,
        theta_d_deg: FloatArray,
        measurement_deg: FloatArray | None,
        confidence: float,
        *,
        captured_tick: int | None = None,
    ) -> bool:
        """Measurements are ignored (open loop); returns False."""
        return False


class NoCompensation(_OpenLoop):
    """θ_c = θ_d (clamped to the joint limits): the open loop, "without compensator".

    Its correction f is always 0, also where the clamp binds.

    Parameters
    ----------
    n_joints
        Number of joints.
    joint_limits
        The command range; default ±90° per joint.
    """

    def __init__(self, n_joints: int, joint_limits: JointLimits | None = None) -> None:
        super().__init__(check_int("n_joints", n_joints, 1, 2), joint_limits)

    def command(
        self, tick: int, theta_d_deg: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """θ_c = θ_d, clamped."""
        check_theta_d(theta_d_deg, self._n)
        if out is None:
            out = np.empty(self._n)
        out[:] = theta_d_deg
        return clamp_command(out, self._lo, self._hi, self._last)


@dataclass(frozen=True, kw_only=True)
class BacklashModel:
    """Backlash-plus-gain hysteresis model per joint (module docstring).

    Attributes
    ----------
    gain
        g per joint (-), > 0.
    half_width_deg
        ε per joint (deg), >= 0: half the dead zone, in command degrees.
    offset_deg
        c per joint (deg).
    """

    gain: tuple[float, ...]
    half_width_deg: tuple[float, ...]
    offset_deg: tuple[float, ...]

    def __post_init__(self) -> None:
        gain = per_joint("gain", self.gain)
        n = len(gain)
        half = per_joint("half_width_deg", self.half_width_deg, n, "gain")
        offset = per_joint("offset_deg", self.offset_deg, n, "gain")
        object.__setattr__(self, "gain", gain)
        object.__setattr__(self, "half_width_deg", half)
        object.__setattr__(self, "offset_deg", offset)
        for g in self.gain:
            check_range("gain", g, 1e-3, 1e3)
        for e in self.half_width_deg:
            check_range("half_width_deg", e, 0.0, 90.0, " deg")
        for c in self.offset_deg:
            check_range("offset_deg", c, -90.0, 90.0, " deg")

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.gain)

    def predict(self, theta_c_deg: FloatArray, initial_deg: FloatArray | None = None) -> FloatArray:
        """The model's output (T, J), deg, for commands (T, J), deg, from the play state 0."""
        cmd = np.asarray(theta_c_deg, dtype=np.float64)
        eps = np.array(self.half_width_deg)
        play = np.zeros(cmd.shape[1]) if initial_deg is None else np.array(initial_deg, float)
        out = np.empty_like(cmd)
        for k in range(cmd.shape[0]):
            play = np.clip(play, cmd[k] - eps, cmd[k] + eps)
            out[k] = play
        return np.array(self.gain) * out + np.array(self.offset_deg)


def _central_velocity(x: FloatArray, dt_s: float, half: int) -> FloatArray:
    """dx/dt (deg/s) as the central difference over ``2 * half`` samples (``half`` <= 1:
    ``numpy.gradient``). The first and last ``half`` samples keep the gradient's value;
    :func:`_erode` drops them."""
    v = np.gradient(x, dt_s)
    if half > 1 and x.size > 2 * half:
        v[half:-half] = (x[2 * half :] - x[: -2 * half]) / (2 * half * dt_s)
    return v


def _erode(mask: NDArray[np.bool_], radius: int) -> NDArray[np.bool_]:
    """``mask`` where every sample within ``radius`` of it is set (the ends count unset)."""
    unset = np.r_[0, np.cumsum(~mask)]
    n = mask.size
    k = np.arange(n)
    lo, hi = k - radius, k + radius + 1
    inside = (lo >= 0) & (hi <= n)
    count = unset[np.clip(hi, 0, n)] - unset[np.clip(lo, 0, n)]
    return inside & (count == 0)


def fit_backlash(
    theta_c_deg: FloatArray,
    theta_deg: FloatArray,
    dt_s: float,
    *,
    mask: NDArray[np.bool_] | None = None,
    moving_threshold_deg_s: float = 2.0,
    velocity_window_s: float = 0.0,
) -> BacklashModel:
    """Fit :class:`BacklashModel` to an open-loop record, per joint, in closed form.

    Parameters
    ----------
    theta_c_deg, theta_deg
        Commands and measured outputs (T, J), deg.
    dt_s
        Sample period (s).
    mask
        Samples to use (T,); e.g. without the first period.
    moving_threshold_deg_s
        Both |θ̇_c| and |θ̇| must exceed it, with the same sign, for a sample to count as
        following a branch (deg/s).
    velocity_window_s
        θ̇ is the central difference of θ over this window (s), and a sample counts only
        if every sample within half a window of it does too, so that no sample of a dead
        zone enters through the window's reach. 0: one sample each side
        (``numpy.gradient``), right for a smooth θ; a quantised θ (an encoder's) needs a
        window over which the branch moves at least a count.

    Raises
    ------
    EndoservoError
        If the shapes disagree or a joint has fewer than :data:`MIN_BRANCH_SAMPLES`
        followed samples in either direction.
    """
    cmd = np.asarray(theta_c_deg, dtype=np.float64)
    out = np.asarray(theta_deg, dtype=np.float64)
    if cmd.ndim != 2 or cmd.shape != out.shape:
        raise EndoservoError(
            f"theta_c_deg {cmd.shape} and theta_deg {out.shape} must both be (T, J)"
        )
    dt = check_positive("dt_s", dt_s)
    thr = check_positive("moving_threshold_deg_s", moving_threshold_deg_s)
    window_s = check_range("velocity_window_s", velocity_window_s, 0.0, MAX_VELOCITY_WINDOW_S, " s")
    half = round(window_s / (2.0 * dt))
    m = np.ones(cmd.shape[0], bool) if mask is None else np.asarray(mask, bool)
    if m.shape != (cmd.shape[0],):
        raise EndoservoError(
            f"mask has shape {m.shape}; expected ({cmd.shape[0]},), one per sample"
        )
    gains, eps, offs = [], [], []
    for j in range(cmd.shape[1]):
        vc = np.gradient(cmd[:, j], dt)
        vo = _central_velocity(out[:, j], dt, half)
        s = np.sign(vc)
        follow = m & (np.abs(vc) > thr) & (np.abs(vo) > thr) & (np.sign(vo) == s)
        follow = _erode(follow, max(half, 1))  # drop the corner samples of each branch
        for direction in (1.0, -1.0):
            count = int(np.sum(follow & (s == direction)))
            if count < MIN_BRANCH_SAMPLES:
                raise EndoservoError(
                    f"joint {j + 1}: only {count} samples follow the "
                    f"{'ascending' if direction > 0 else 'descending'} branch; valid: at least "
                    f"{MIN_BRANCH_SAMPLES} (use a trajectory that moves both ways)"
                )
        a = np.column_stack([cmd[follow, j], s[follow], np.ones(int(follow.sum()))])
        (g, b, c), *_ = np.linalg.lstsq(a, out[follow, j], rcond=None)
        if g <= 0.0:
            raise EndoservoError(f"joint {j + 1}: fitted gain {g:g} <= 0; the record is unusable")
        gains.append(float(g))
        eps.append(float(max(-b / g, 0.0)))
        offs.append(float(c))
    return BacklashModel(gain=tuple(gains), half_width_deg=tuple(eps), offset_deg=tuple(offs))


@dataclass(frozen=True, kw_only=True)
class FeedForwardConfig:
    """How the model-based feed-forward is identified and applied.

    Attributes
    ----------
    identification_bend_deg
        Sheath bend of the identification run (deg); the classical approach uses 0°.
    identification_periods
        Periods of the reference sine run open loop for identification (the first is
        discarded).
    velocity_scale_deg_s
        v_s of the smooth sign tanh(θ̇_d / v_s), deg/s.
    moving_threshold_deg_s
        See :func:`fit_backlash`.
    velocity_window_s
        The window of the encoder reading's velocity in the identification (s; see
        :func:`fit_backlash`). 200 ms spans a 0.9° count from 4.5 °/s (the reference
        sine's branches move at up to 35 °/s for θ1 and 63 °/s for θ2). Over 50 ms the
        reading's velocity jitters between one count and two, which moved the samples
        chosen and the fitted half-widths by 0.8–0.9° against the true angle's fit.
    joint_limits
        The command range; ``None``: ±90° per joint.
    """

    identification_bend_deg: float = 0.0
    identification_periods: int = 3
    velocity_scale_deg_s: float = 5.0
    moving_threshold_deg_s: float = 2.0
    velocity_window_s: float = 0.2
    joint_limits: JointLimits | None = None

    def __post_init__(self) -> None:
        check_sheath_bend_deg(self.identification_bend_deg, "identification_bend_deg")
        check_int("identification_periods", self.identification_periods, 2, 100)
        check_positive("velocity_scale_deg_s", self.velocity_scale_deg_s)
        check_positive("moving_threshold_deg_s", self.moving_threshold_deg_s)
        check_range("velocity_window_s", self.velocity_window_s, 0.0, MAX_VELOCITY_WINDOW_S, " s")
        check_joint_limits(self.joint_limits)


class ModelFeedForward(_OpenLoop):
    """Inverse backlash feed-forward: θ_c = (θ_d − c)/g + ε·tanh(θ̇_d / v_s), clamped.

    Parameters
    ----------
    model
        The identified model.
    dt_s
        Control period (s), for θ̇_d.
    config
        Smooth-sign scale and joint limits.
    """

    def __init__(
        self, model: BacklashModel, dt_s: float, config: FeedForwardConfig | None = None
    ) -> None:
        if not isinstance(model, BacklashModel):
            raise EndoservoError(f"model={model!r} is not a BacklashModel")
        if config is not None and not isinstance(config, FeedForwardConfig):
            raise EndoservoError(f"config={config!r} is not a FeedForwardConfig")
        self.model = model
        self.config = config or FeedForwardConfig()
        self._dt_s = check_positive("dt_s", dt_s)
        n = model.n_joints
        super().__init__(n, self.config.joint_limits)
        self._inv_g = 1.0 / np.array(model.gain)
        self._eps = np.array(model.half_width_deg)
        self._c = np.array(model.offset_deg)
        self._inv_vs_dt = 1.0 / (self.config.velocity_scale_deg_s * self._dt_s)
        self._prev = np.zeros(n)
        self._tmp = np.zeros(n)

    def reset(self) -> None:
        """Back to rest at θ_d = 0."""
        super().reset()
        self._prev[:] = 0.0

    def command(
        self, tick: int, theta_d_deg: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """The inverse model's command θ_c (J,), deg, clamped to the joint limits.

        A non-finite θ_d joint takes what :func:`clamp_command` gives it (its last command
        for NaN, its joint limit for ±inf) and keeps its f and its previous θ_d, so that
        the next finite θ_d is inverted as if that tick had not happened.
        """
        check_theta_d(theta_d_deg, self.n_joints)
        if out is None:
            out = np.empty(self.n_joints)
        d = np.asarray(theta_d_deg, dtype=np.float64)
        finite = np.isfinite(d)
        v = self._tmp
        np.subtract(d, self._prev, out=v)
        v *= self._inv_vs_dt
        np.tanh(v, out=v)
        v *= self._eps
        np.subtract(d, self._c, out=out)
        out *= self._inv_g
        out += v
        clamp_command(out, self._lo, self._hi, self._last)
        if finite.all():
            np.subtract(out, d, out=self._f)
            self._prev[:] = d
        else:
            self._f[finite] = out[finite] - d[finite]
            self._prev[finite] = d[finite]
        return out
