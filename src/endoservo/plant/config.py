"""Configuration of the tendon-sheath plant: physics, motors, encoder and time step.

All configs are frozen, keyword-only dataclasses validated in ``__post_init__``; each
error names the field, the bad value and the valid range. They serialise to plain dicts
(:func:`config_to_dict`) and back (:func:`plant_config_from_dict`), which is what a
profile file holds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from endoservo.errors import EndoservoError, check_fields, check_int, check_positive, check_range
from endoservo.kinematics import KinematicsConfig

#: The largest extra sheath bend accepted (deg): two full loops.
MAX_SHEATH_BEND_DEG = 720.0

# Upper bounds of the physical parameters: generous for any tendon-sheath instrument, so
# that a typo in a profile (1e300) is refused with its name instead of simulating a joint
# that never moves or commanding motors to absurd angles.
#: Pretension range (N).
PRETENSION_RANGE_N = (1e-3, 1e3)
#: Tendon length inside the sheath (mm): 1 mm to 100 m.
TENDON_LENGTH_RANGE_MM = (1.0, 1e5)
#: Tendon EA (N): from a rubber thread to a 10 mm steel rod.
TENDON_EA_RANGE_N = (1.0, 1e8)
#: Largest backbone stiffness (N·mm/rad) and joint damping (N·mm·s/rad).
MAX_JOINT_STIFFNESS = 1e6
#: Largest sheath drag (N·s/mm).
MAX_SHEATH_DAMPING_NS_PER_MM = 1e6
#: Slowest motor position loop (s), fastest motor (deg/s) and finest resolution
#: (counts per revolution) of a motor or an encoder.
MAX_MOTOR_TIME_CONSTANT_S = 10.0
MAX_MOTOR_SPEED_DEG_S = 1e7
MAX_COUNTS_PER_REV = 2**24


@dataclass(frozen=True, kw_only=True)
class TendonSheathParams:
    """Physical parameters shared by every tendon of the instrument.

    The defaults are a generic, soft (EA = 1 kN) tendon: its friction dead zone swallows
    most of the motion (at 0° bend the joint sweeps about 8° of a 55° peak-to-peak
    command). That suits unit tests of the mechanics, not experiments. For an instrument
    that behaves like the bench, use a fitted profile: ``load_profile("paper").plant``
    or ``"recorded"`` (:mod:`endoservo.plant.profiles`).

    Attributes
    ----------
    friction_coefficient
        Coulomb friction coefficient μ between tendon and sheath (-).
    routing_bend_deg
        Cumulative bend Φ0 of the routing in the straight ("0°") configuration (deg):
        the instrument's own curvature, the insertion tube and the pulleys. The
        configuration's extra bend is added to it.
    pretension_n
        Tension T0 of every tendon at rest (N).
    tendon_length_mm
        Length L of each tendon inside the sheath (mm).
    tendon_ea_n
        Effective axial stiffness EA of a tendon (N). It lumps the wire's own stiffness
        and the sheath's axial compression, which on a real bench dominates.
    backbone_stiffness_nmm_per_rad
        Rotational stiffness of the joint's backbone (the SUS spring), N·mm/rad.
    joint_damping_nmms_per_rad
        Viscous damping of the joint, N·mm·s/rad.
    sheath_damping_ns_per_mm
        Viscous drag of a whole tendon in its sheath, N·s/mm, spread over the nodes.
        It makes the loop grow slowly with speed; at slow speeds the plant is rate
        independent.
    n_elements
        Number N of elastic elements a tendon is discretised into.
    """

    friction_coefficient: float = 0.1
    routing_bend_deg: float = 180.0
    pretension_n: float = 5.0
    tendon_length_mm: float = 1000.0
    tendon_ea_n: float = 1000.0
    backbone_stiffness_nmm_per_rad: float = 0.5
    joint_damping_nmms_per_rad: float = 0.01
    sheath_damping_ns_per_mm: float = 0.0
    n_elements: int = 24

    def __post_init__(self) -> None:
        check_range("friction_coefficient", self.friction_coefficient, 0.0, 2.0)
        check_range("routing_bend_deg", self.routing_bend_deg, 0.0, 2.0 * MAX_SHEATH_BEND_DEG)
        check_range("pretension_n", self.pretension_n, *PRETENSION_RANGE_N, " N")
        check_range("tendon_length_mm", self.tendon_length_mm, *TENDON_LENGTH_RANGE_MM, " mm")
        check_range("tendon_ea_n", self.tendon_ea_n, *TENDON_EA_RANGE_N, " N")
        check_positive("backbone_stiffness_nmm_per_rad", self.backbone_stiffness_nmm_per_rad,
                       allow_zero=True, high=MAX_JOINT_STIFFNESS)  # fmt: skip
        check_positive("joint_damping_nmms_per_rad", self.joint_damping_nmms_per_rad,
                       allow_zero=True, high=MAX_JOINT_STIFFNESS)  # fmt: skip
        check_positive("sheath_damping_ns_per_mm", self.sheath_damping_ns_per_mm,
                       allow_zero=True, high=MAX_SHEATH_DAMPING_NS_PER_MM)  # fmt: skip
        check_int("n_elements", self.n_elements, 2, 400)

    @property
    def compliance_mm_per_n(self) -> float:
        """L/EA: the stretch of a whole tendon per newton (mm/N)."""
        return self.tendon_length_mm / self.tendon_ea_n


@dataclass(frozen=True, kw_only=True)
class MotorConfig:
    """A position-controlled servo (Dynamixel XM430-like) driving one tendon.

    Attributes
    ----------
    counts_per_rev
        Position resolution (counts per motor revolution); 0 means continuous.
    time_constant_s
        Time constant of the position loop (s); 0 means the motor reaches each command
        within one step (rate limit permitting).
    max_speed_deg_s
        Rate limit (deg/s of motor shaft).
    """

    counts_per_rev: int = 4096
    time_constant_s: float = 0.004
    max_speed_deg_s: float = 270.0

    def __post_init__(self) -> None:
        check_int("counts_per_rev", self.counts_per_rev, 0, MAX_COUNTS_PER_REV)
        check_positive("time_constant_s", self.time_constant_s, allow_zero=True,
                       high=MAX_MOTOR_TIME_CONSTANT_S)  # fmt: skip
        check_positive("max_speed_deg_s", self.max_speed_deg_s, high=MAX_MOTOR_SPEED_DEG_S)

    @property
    def resolution_deg(self) -> float:
        """One count in degrees (0 when continuous)."""
        return 360.0 / self.counts_per_rev if self.counts_per_rev else 0.0


@dataclass(frozen=True, kw_only=True)
class EncoderConfig:
    """The joint encoder. Dataset labels come from it; metrics use the true angle.

    Attributes
    ----------
    counts_per_rev
        Counts per revolution; the paper's encoder has 400 (0.9° per count). 0 means
        an ideal encoder.
    """

    counts_per_rev: int = 400

    def __post_init__(self) -> None:
        check_int("counts_per_rev", self.counts_per_rev, 0, MAX_COUNTS_PER_REV)

    @property
    def resolution_deg(self) -> float:
        """One count in degrees (0 for an ideal encoder)."""
        return 360.0 / self.counts_per_rev if self.counts_per_rev else 0.0

    def quantise_deg(self, theta_deg: Any) -> Any:
        """The encoder's reading of the true angle ``theta_deg`` (deg)."""
        import numpy as np

        res = self.resolution_deg
        theta = np.asarray(theta_deg, dtype=np.float64)
        return theta if res == 0.0 else np.round(theta / res) * res


@dataclass(frozen=True, kw_only=True)
class PlantConfig:
    """Everything that defines a simulated instrument, apart from the sheath's configuration.

    Attributes
    ----------
    tendon
        Tendon-sheath physics.
    motor
        The four motors (two per joint).
    encoder
        The joint encoders.
    kinematics
        Geometry of each rolling joint (both joints are identical).
    dt_s
        Plant and control period (s); 0.001 is the paper's 1 kHz.
    n_joints
        Number of joints: 2 for the instrument (pitch, yaw), 1 for a 1-DOF bench.
    """

    tendon: TendonSheathParams = field(default_factory=TendonSheathParams)
    motor: MotorConfig = field(default_factory=MotorConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    dt_s: float = 0.001
    n_joints: int = 2

    def __post_init__(self) -> None:
        check_range("dt_s", self.dt_s, 1e-5, 0.05)
        check_int("n_joints", self.n_joints, 1, 2)


def check_sheath_bend_deg(value: float, name: str = "sheath_bend_deg") -> float:
    """Validate a configuration's extra sheath bend (deg): a continuous value in [0, 720]."""
    return check_range(name, value, 0.0, MAX_SHEATH_BEND_DEG, " deg")


def total_bend_rad(params: TendonSheathParams, sheath_bend_deg: float) -> float:
    """Total bend Φ = Φ0 + configuration bend, in radians."""
    return math.radians(params.routing_bend_deg + check_sheath_bend_deg(sheath_bend_deg))


def config_to_dict(config: Any) -> dict[str, Any]:
    """A dataclass config as a plain, JSON-ready dict (nested)."""
    return dataclasses.asdict(config)


def _build(cls: type, data: Any, where: str) -> Any:
    return cls(**check_fields(where, data, cls))


def plant_config_from_dict(data: dict[str, Any]) -> PlantConfig:
    """Rebuild a :class:`PlantConfig` from :func:`config_to_dict`'s output, validating it."""
    if not isinstance(data, dict):
        raise EndoservoError("plant config must be a JSON object")
    parts = {
        "tendon": TendonSheathParams,
        "motor": MotorConfig,
        "encoder": EncoderConfig,
        "kinematics": KinematicsConfig,
    }
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key in parts:
            kwargs[key] = _build(parts[key], value, f"plant config '{key}'")
        elif key in ("dt_s", "n_joints"):
            kwargs[key] = value
        else:
            raise EndoservoError(
                f"plant config has unknown key {key!r}; "
                f"valid: {sorted([*parts, 'dt_s', 'n_joints'])}"
            )
    return PlantConfig(**kwargs)
