"""The tendon-sheath plant: a small stateful class over the pure kernels in :mod:`.physics`.

Every plant (this one, and :class:`~endoservo.plant.boucwen.BoucWenPlant`) implements the
:class:`Plant` protocol: it takes joint-angle *commands* θ_c (deg) at the control rate,
maps them through the nominal kinematics (Eq. 1-6) to motor commands, and returns what
the joint really did. The closed-loop runner cannot tell the plants apart, nor a real
bench behind the same protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, as_float_array
from endoservo.kinematics import joint_from_motors_deg, motors_from_joint_deg
from endoservo.plant import physics
from endoservo.plant.config import PlantConfig, check_sheath_bend_deg, total_bend_rad

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PlantReading:
    """What the plant reports after one step (J = number of joints).

    Attributes
    ----------
    theta_deg
        True joint angles (J,), deg. Metrics use these.
    encoder_deg
        Encoder readings (J,), deg: quantised. Dataset labels use these.
    theta_vel_deg_s
        Joint velocities (J,), deg/s.
    motor_deg
        Motor positions (J, 2), deg: columns are motors a and b.
    """

    theta_deg: FloatArray
    encoder_deg: FloatArray
    theta_vel_deg_s: FloatArray
    motor_deg: FloatArray


@dataclass(frozen=True)
class PlantTrajectory:
    """A simulated open-loop trajectory (T steps, J joints).

    Attributes
    ----------
    t_s
        Times (T,), s, at the end of each step.
    theta_cmd_deg
        Joint commands (T, J), deg.
    theta_deg
        True joint angles (T, J), deg.
    encoder_deg
        Encoder readings (T, J), deg.
    motor_deg
        Motor positions (T, J, 2), deg; NaN for plants without motors.
    tension_n
        Motor-side tendon tensions (T, J, 2), N; NaN for plants without tendons.
    """

    t_s: FloatArray
    theta_cmd_deg: FloatArray
    theta_deg: FloatArray
    encoder_deg: FloatArray
    motor_deg: FloatArray
    tension_n: FloatArray


@dataclass(frozen=True)
class PlantState:
    """A copy of a :class:`TendonSheathPlant`'s full state (J joints, M = 2N − 1 nodes).

    For model-based analysis (look-ahead, observers): :meth:`TendonSheathPlant.snapshot`
    takes one and :meth:`TendonSheathPlant.restore` puts it back, after which the plant
    continues exactly as it would have from that instant.

    Attributes
    ----------
    y
        Node displacements (J, M): tendon nodes in mm, the joint angle (index N − 1) in rad.
    slip
        Stick (0) or slip direction (±1) of every node (J, M), int8, after the last
        step. Each step's problem has a unique solution, so this is only the solver's
        warm start: it saves iterations, it does not change the trajectory.
    motor_deg
        Motor positions (J, 2), deg.
    """

    y: FloatArray
    slip: NDArray[np.int8]
    motor_deg: FloatArray


@runtime_checkable
class Plant(Protocol):
    """What every plant (simulated or real) offers the closed loop."""

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        ...

    @property
    def dt_s(self) -> float:
        """Control period (s)."""
        ...

    def reset(self) -> None:
        """Return to the initial state (joints at 0°, at rest)."""
        ...

    def step(self, theta_cmd_deg: FloatArray) -> PlantReading:
        """Apply one period of joint commands (J,), deg, and report the result."""
        ...

    def simulate(self, theta_cmd_deg: FloatArray) -> PlantTrajectory:
        """Apply a whole command trajectory (T, J), deg, from the current state."""
        ...


def check_commands(theta_cmd_deg: FloatArray, n_joints: int, *, trajectory: bool) -> FloatArray:
    """Validate joint commands: shape (J,) or (T, J), finite, within ±90°."""
    cmd = as_float_array("theta_cmd_deg", theta_cmd_deg, "degrees")
    want = "(T, J)" if trajectory else "(J,)"
    if cmd.ndim != (2 if trajectory else 1) or cmd.shape[-1] != n_joints:
        raise EndoservoError(
            f"theta_cmd_deg has shape {cmd.shape}; expected {want} with J={n_joints} joints"
        )
    if not np.all(np.isfinite(cmd)):
        raise EndoservoError("theta_cmd_deg contains NaN or infinity; commands must be finite")
    if np.any(np.abs(cmd) > 90.0):
        worst = float(cmd.flat[np.argmax(np.abs(cmd))])
        raise EndoservoError(f"theta_cmd_deg={worst:g} is out of range; valid: -90 to 90 deg")
    return cmd


class TendonSheathPlant:
    """The physics plant: two antagonistic tendons per joint through a bent sheath.

    Parameters
    ----------
    config
        The instrument (physics, motors, encoder, kinematics, time step).
    sheath_bend_deg
        The configuration's extra sheath bend (deg), continuous in [0, 720]; the paper's
        configurations are 0, 90, 180 and 270.

    Notes
    -----
    Deterministic: the plant has no noise of its own, so a seed is not needed; two
    plants with the same config and commands produce identical trajectories.
    """

    def __init__(self, config: PlantConfig, sheath_bend_deg: float = 0.0) -> None:
        self.config = config
        self.sheath_bend_deg = check_sheath_bend_deg(sheath_bend_deg)
        t = config.tendon
        self._n = t.n_elements - 1
        m = 2 * self._n + 1
        self._params = self._pack(config, sheath_bend_deg)
        self._frictional = np.ones(m, dtype=np.bool_)
        self._frictional[self._n] = False
        self._work = np.zeros((physics.WORK_ROWS, m))
        self._stats = np.zeros(3)
        self._y = np.zeros((config.n_joints, m))
        self._slip = np.zeros((config.n_joints, m), dtype=np.int8)
        self._q = np.zeros((config.n_joints, 2))
        self.reset()

    @staticmethod
    def _pack(config: PlantConfig, sheath_bend_deg: float) -> FloatArray:
        t, k, mo = config.tendon, config.kinematics, config.motor
        n = t.n_elements - 1
        p = np.zeros(physics.N_PARAMS)
        p[physics.P_K_E] = t.n_elements * t.tendon_ea_n / t.tendon_length_mm
        p[physics.P_T0] = t.pretension_n
        p[physics.P_MU_DPHI] = t.friction_coefficient * total_bend_rad(t, sheath_bend_deg) / n
        p[physics.P_R] = k.rolling_radius_mm
        p[physics.P_B] = k.hole_height_mm
        p[physics.P_D] = k.hole_offset_mm
        p[physics.P_KJ] = t.backbone_stiffness_nmm_per_rad
        p[physics.P_CJ] = t.joint_damping_nmms_per_rad
        p[physics.P_CN] = t.sheath_damping_ns_per_mm / n
        p[physics.P_MOTOR_K] = k.motor_deg_per_mm
        p[physics.P_MOTOR_RES] = mo.resolution_deg
        p[physics.P_MOTOR_TAU] = mo.time_constant_s
        p[physics.P_MOTOR_VMAX] = mo.max_speed_deg_s
        p[physics.P_Q_A0] = k.q_a0_deg
        p[physics.P_Q_B0] = k.q_b0_deg
        return p

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self.config.n_joints

    @property
    def dt_s(self) -> float:
        """Control period (s)."""
        return self.config.dt_s

    @property
    def solver_stats(self) -> dict[str, float]:
        """Diagnostics since the last reset: steps, mean active-set iterations, fallbacks."""
        steps = max(self._stats[0], 1.0)
        return {
            "steps": float(self._stats[0]),
            "mean_iterations": float(self._stats[1] / steps),
            "fallbacks": float(self._stats[2]),
        }

    def reset(self) -> None:
        """Joints at 0°, motors at their initial positions, tendons at pretension, all stuck."""
        k = self.config.kinematics
        self._y[:] = 0.0
        self._slip[:] = 0
        self._q[:, 0] = k.q_a0_deg
        self._q[:, 1] = k.q_b0_deg
        self._stats[:] = 0.0

    def snapshot(self) -> PlantState:
        """A copy of the full state (see :class:`PlantState`); the solver counters excluded."""
        return PlantState(y=self._y.copy(), slip=self._slip.copy(), motor_deg=self._q.copy())

    def restore(self, state: PlantState) -> None:
        """Put back a state taken by :meth:`snapshot` of a plant with the same config."""
        if not isinstance(state, PlantState):
            raise EndoservoError(
                f"state is a {type(state).__name__}, not a PlantState; take one with snapshot()"
            )
        for name, value, target in (
            ("state.y", state.y, self._y),
            ("state.slip", state.slip, self._slip),
            ("state.motor_deg", state.motor_deg, self._q),
        ):
            arr = np.asarray(value)
            if arr.shape != target.shape:
                raise EndoservoError(
                    f"{name} has shape {arr.shape}; expected {target.shape} for this plant"
                )
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                raise EndoservoError(f"{name} contains NaN or infinity; valid: finite values")
        if not np.isin(state.slip, (-1, 0, 1)).all():
            raise EndoservoError("state.slip has values outside {-1, 0, 1}")
        self._y[:] = state.y
        self._slip[:] = state.slip
        self._q[:] = state.motor_deg

    @property
    def theta_deg(self) -> FloatArray:
        """Current true joint angles (J,), deg."""
        return np.rad2deg(self._y[:, self._n])

    def motor_commands_deg(self, theta_cmd_deg: FloatArray) -> FloatArray:
        """Motor commands (..., J, 2) in deg for joint commands (..., J) through Eq. 5-6."""
        qa, qb = motors_from_joint_deg(theta_cmd_deg, self.config.kinematics)
        return np.stack([qa, qb], axis=-1)

    def step(self, theta_cmd_deg: FloatArray) -> PlantReading:
        """Apply joint commands (J,), deg, for one period."""
        cmd = check_commands(theta_cmd_deg, self.n_joints, trajectory=False)
        theta_old = self._y[:, self._n].copy()
        physics.plant_step(
            self._y, self._slip, self._q, self.motor_commands_deg(cmd), self._n, self._params,
            self.dt_s, self._work, self._frictional, self._stats,
        )  # fmt: skip
        theta = self.theta_deg
        return PlantReading(
            theta_deg=theta,
            encoder_deg=self.config.encoder.quantise_deg(theta),
            theta_vel_deg_s=np.rad2deg(self._y[:, self._n] - theta_old) / self.dt_s,
            motor_deg=self._q.copy(),
        )

    def simulate(self, theta_cmd_deg: FloatArray) -> PlantTrajectory:
        """Apply a command trajectory (T, J), deg, from the current state."""
        cmd = check_commands(theta_cmd_deg, self.n_joints, trajectory=True)
        steps = cmd.shape[0]
        q_cmd = np.ascontiguousarray(self.motor_commands_deg(cmd))
        theta = np.empty((steps, self.n_joints))
        tension = np.empty((steps, self.n_joints, 2))
        motor = np.empty((steps, self.n_joints, 2))
        physics.plant_simulate(
            self._y, self._slip, self._q, q_cmd, self._n, self._params, self.dt_s, self._work,
            self._frictional, self._stats, theta, tension, motor,
        )  # fmt: skip
        theta_deg = np.rad2deg(theta)
        return PlantTrajectory(
            t_s=self.dt_s * np.arange(1, steps + 1),
            theta_cmd_deg=cmd,
            theta_deg=theta_deg,
            encoder_deg=self.config.encoder.quantise_deg(theta_deg),
            motor_deg=motor,
            tension_n=tension,
        )

    def tension_profiles_n(self) -> FloatArray:
        """Element tensions (J, 2, N) in N, motor end first: [joint, tendon a/b, element]."""
        n, p = self._n, self._params
        out = np.empty((self.n_joints, 2, n + 1))
        for j in range(self.n_joints):
            geo = physics.joint_geometry(
                self._y[j, n], p[physics.P_R], p[physics.P_B], p[physics.P_D]
            )
            xa = (self._q[j, 0] - p[physics.P_Q_A0]) / p[physics.P_MOTOR_K]
            xb = (self._q[j, 1] - p[physics.P_Q_B0]) / p[physics.P_MOTOR_K]
            physics.tendon_tensions(self._y[j], n, xa, xb, geo[0], geo[1], p[physics.P_K_E],
                                    p[physics.P_T0], out[j, 0], out[j, 1])  # fmt: skip
        return out

    def ideal_joint_deg(self) -> FloatArray:
        """The joint angles that the current motor positions would give with ideal wires."""
        return joint_from_motors_deg(self._q[:, 0], self._q[:, 1], self.config.kinematics)
