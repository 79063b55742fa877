"""The tendon-sheath physics against closed forms and an independent solver."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from endoservo.experiments.metrics import loop_area_deg2, loop_width_deg
from endoservo.experiments.plant_sweep import run_open_loop
from endoservo.experiments.trajectories import SineTrajectory
from endoservo.kinematics import KinematicsConfig, motors_from_joint_deg
from endoservo.plant import physics
from endoservo.plant.config import (
    EncoderConfig,
    MotorConfig,
    PlantConfig,
    TendonSheathParams,
    total_bend_rad,
)
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant

CAPSTAN_REL_TOL = 0.01  # the 1 %
# Against the discrete capstan the kernel is off only by its explicit capacities (tensions
# at the start of each step lag the ramp by one step): 4e-6 to 1e-5 here. A capacity taken
# from one side's tension instead of the mean costs 9e-4 to 2.3e-2.
DISCRETE_CAPSTAN_REL_TOL = 1e-4
DEAD_ZONE_REL_TOL = 0.03  # discretisation with 48 elements
DEAD_ZONE_MOTION_DEG = 1e-3  # the joint counts as moving beyond this
QP_TOL = 1e-6

IDEAL_MOTOR = MotorConfig(counts_per_rev=0, time_constant_s=0.0, max_speed_deg_s=1e4)
IDEAL_ENCODER = EncoderConfig(counts_per_rev=0)


def one_joint(**tendon) -> PlantConfig:
    base = dict(joint_damping_nmms_per_rad=0.0, sheath_damping_ns_per_mm=0.0)
    base.update(tendon)
    return PlantConfig(tendon=TendonSheathParams(**base), motor=IDEAL_MOTOR,
                       encoder=IDEAL_ENCODER, n_joints=1)  # fmt: skip


def ramp(a_deg: float, b_deg: float, steps: int) -> np.ndarray:
    return np.linspace(a_deg, b_deg, steps)[:, None]


def test_active_set_solver_matches_generic_convex_solver():
    rng = np.random.default_rng(3)
    m = 9
    off = -rng.uniform(0.5, 2.0, m - 1)
    diag = np.abs(np.concatenate([[0.0], off])) + np.abs(np.concatenate([off, [0.0]])) + 0.3
    g = rng.normal(0.0, 2.0, m)
    cap = rng.uniform(0.0, 1.5, m)
    fric = np.ones(m, dtype=np.bool_)
    fric[4] = False
    slip = np.zeros(m, dtype=np.int8)
    delta = np.zeros(m)
    it = physics.solve_friction_qp(diag, off, g, cap, fric, slip, delta, np.zeros((4, m)))
    assert it > 0
    h = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    c = np.where(fric, cap, 0.0)

    def f(z):  # δ = p − q with p, q ≥ 0 turns the L1 term into a linear one
        p, q = z[:m], z[m:]
        d = p - q
        val = 0.5 * d @ h @ d + g @ d + c @ (p + q)
        grad = h @ d + g
        return val, np.concatenate([grad + c, -grad + c])

    bounds = [(0, None)] * m + [(0, None)] * m
    bounds[m + 4] = (0, 0)  # the free node: δ = p only (no friction to split)
    bounds[4] = (None, None)
    ref = minimize(f, np.zeros(2 * m), jac=True, bounds=bounds, method="L-BFGS-B",
                   options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10_000})  # fmt: skip
    np.testing.assert_allclose(delta, ref.x[:m] - ref.x[m:], atol=QP_TOL)


def test_solver_finishes_exactly_where_block_pivoting_cycles():
    """A step QP captured from the `paper` profile at 180°, on which the active-set method
    cycles from its warm start: the coarse descent + restart must still return the exact
    minimiser, i.e. satisfy the stick/slip optimality conditions at every node."""
    case = json.loads((Path(__file__).parent / "data" / "cycling_qp.json").read_text())
    diag, off, g, cap = (np.array(case[k]) for k in ("diag", "off", "g", "cap"))
    fric = np.array(case["frictional"], dtype=np.bool_)
    m = diag.size
    slip = np.array(case["slip0"], dtype=np.int8)
    # the plain active-set method cycles on it
    assert physics._active_set(diag, off, g, cap, fric, slip.copy(), np.zeros(m),
                               np.zeros((4, m)), 200) == -1  # fmt: skip
    delta = np.zeros(m)
    assert physics.solve_friction_qp(diag, off, g, cap, fric, slip, delta, np.zeros((4, m))) == -1
    h = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    force = -(h @ delta + g)  # what friction must hold at each node
    moving = delta != 0.0
    np.testing.assert_allclose(force[~fric], 0.0, atol=1e-9)
    np.testing.assert_allclose(force[moving & fric], (cap * np.sign(delta))[moving & fric],
                               atol=1e-9)  # fmt: skip
    assert (np.abs(force[~moving & fric]) <= cap[~moving & fric] + 1e-9).all()
    assert moving.any() and (~moving & fric).any()  # both stick and slip occur


@pytest.mark.parametrize("bend_deg", [0.0, 135.0, 360.0])
def test_full_slip_transmission_is_capstan(bend_deg):
    cfg = one_joint(friction_coefficient=0.15, routing_bend_deg=90.0, tendon_ea_n=4000.0,
                    backbone_stiffness_nmm_per_rad=20.0, n_elements=32)  # fmt: skip
    plant = TendonSheathPlant(cfg, bend_deg)
    plant.simulate(ramp(0.0, 40.0, 8000))
    ta = plant.tension_profiles_n()[0, 0]
    phi = total_bend_rad(cfg.tendon, bend_deg)
    expected = physics.capstan_transmission(0.15, phi)
    assert ta[-1] / ta[0] == pytest.approx(expected, rel=CAPSTAN_REL_TOL)
    # The kernel's own discretisation: n = N - 1 frictional nodes of Φ/n each.
    discrete = physics.discrete_capstan_transmission(0.15, phi, cfg.tendon.n_elements - 1)
    assert ta[-1] / ta[0] == pytest.approx(discrete, rel=DISCRETE_CAPSTAN_REL_TOL)
    # The pulling tendon is slipping along its whole length.
    assert np.all(plant._slip[0, : cfg.tendon.n_elements - 1] == 1)


def test_discrete_capstan_converges_to_exponential():
    # The docstring's claim: relative error about n·c³/12, c = μΦ/n.
    mu, phi, n = 0.3, 2 * math.pi, 48
    c = mu * phi / n
    exact = physics.capstan_transmission(mu, phi)
    rel_err = abs(physics.discrete_capstan_transmission(mu, phi, n) / exact - 1.0)
    assert rel_err == pytest.approx(n * c**3 / 12, rel=0.05)


def test_dead_zone_after_reversal_matches_derivation():
    n_el = 48
    cfg = one_joint(friction_coefficient=0.2, routing_bend_deg=180.0, tendon_ea_n=30000.0,
                    backbone_stiffness_nmm_per_rad=0.0, n_elements=n_el)  # fmt: skip
    t = cfg.tendon
    plant = TendonSheathPlant(cfg, 90.0)
    plant.simulate(ramp(0.0, 30.0, 6000))
    theta_rev = plant.theta_deg[0]
    prof = plant.tension_profiles_n()[0]
    phi = total_bend_rad(t, 90.0)
    # Wire each tendon must travel back before its distal end feels the reversal.
    need_a = physics.dead_zone_wire_mm(prof[0, -1], t.friction_coefficient, phi,
                                       t.tendon_length_mm, t.tendon_ea_n)  # fmt: skip
    need_b = physics.dead_zone_wire_mm(prof[1, -1], t.friction_coefficient, phi,
                                       t.tendon_length_mm, t.tendon_ea_n)  # fmt: skip
    back = np.linspace(30.0, 0.0, 30001)
    qa, qb = motors_from_joint_deg(back, cfg.kinematics)
    travel_a = np.abs(qa - qa[0]) / cfg.kinematics.motor_deg_per_mm
    travel_b = np.abs(qb - qb[0]) / cfg.kinematics.motor_deg_per_mm
    # The joint moves as soon as either tendon's slip front reaches the joint.
    predicted_deg = 30.0 - max(
        back[np.argmax(travel_a >= need_a)], back[np.argmax(travel_b >= need_b)]
    )
    out = plant.simulate(back[:, None]).theta_deg[:, 0]
    moved = np.argmax(np.abs(out - theta_rev) > DEAD_ZONE_MOTION_DEG)
    measured_deg = 30.0 - back[moved]
    assert measured_deg > 1.0  # a real dead zone, not a first-step artefact
    assert measured_deg == pytest.approx(predicted_deg, rel=DEAD_ZONE_REL_TOL)


@pytest.mark.parametrize("bend_deg", [0.0, 90.0, 180.0])
def test_loop_width_is_twice_the_antagonistic_backlash(bend_deg):
    """The steady loop of a frictional antagonistic pair is a backlash of width 2ε.

    `antagonistic_backlash_deg` assumes no backbone spring, both tendons in full slip and
    small angles: equal moment arms d at the joint (so both carry the same distal tension)
    and equal and opposite stretches ±d·ε. The rolling joint's arms are
    d·cos(θ/2) ∓ (R − B)·sin(θ/2); with the default R − B = d the arms differ by a
    fraction ≈ θ at θ = ±ε, which unbalances the distal tensions and narrows the loop by
    6-8 % here (a first-order effect outside the closed form). So the wire holes sit at
    the rolling surface (R − B = 1 µm): a pulley of arm d·cos(θ/2).
    """
    amp_deg = 20.0  # well beyond the dead zone 2ε (at most 8.4°): both tendons in full slip
    cfg = dataclasses.replace(
        one_joint(
            friction_coefficient=0.2,
            routing_bend_deg=90.0,
            tendon_ea_n=2e4,
            backbone_stiffness_nmm_per_rad=0.0,
            n_elements=32,
        ),
        kinematics=KinematicsConfig(rolling_radius_mm=2.5, hole_height_mm=2.499),
    )
    t = cfg.tendon
    traj = SineTrajectory(amplitude_deg=(amp_deg,), offset_deg=(0.0,), phase_deg=(0.0,),
                          periods=3)  # fmt: skip
    run = run_open_loop(cfg, bend_deg, traj)
    width = loop_width_deg(run.theta_d_deg[:, 0], run.theta_deg[:, 0], run.evaluated)
    eps = physics.antagonistic_backlash_deg(
        t.pretension_n, t.friction_coefficient, total_bend_rad(t, bend_deg),
        t.compliance_mm_per_n, cfg.kinematics.hole_offset_mm,
    )  # fmt: skip
    # Exact at θ = 0. Elsewhere the full-slip stretch d·cos(θ/2)·(θ_d − θ) is the same,
    # so the gap is 2ε/cos(θ/2), and the metric takes the widest level, out to the 95th
    # percentile of θ_d (< amp): 2ε <= width <= 2ε/cos(amp/2), +1.5 % at 20°. The metric
    # compares the branches at equal θ_d, so no slack is needed (measured: 1.005-1.010 × 2ε).
    widest = 2.0 * eps / math.cos(math.radians(amp_deg) / 2.0)
    assert 2.0 * eps <= width <= widest


def test_no_friction_no_hysteresis():
    cfg = one_joint(
        friction_coefficient=0.0, tendon_ea_n=6000.0, backbone_stiffness_nmm_per_rad=4.0
    )
    traj = SineTrajectory(amplitude_deg=(40.0,), offset_deg=(0.0,), phase_deg=(0.0,), periods=3)
    run = run_open_loop(cfg, 270.0, traj)
    d, a, m = run.theta_d_deg[:, 0], run.theta_deg[:, 0], run.evaluated
    # measured 5e-8° and 9e-4 deg²: quasi-static and frictionless, the loop is the
    # motor's lag alone (a friction leak of μ ≈ 2e-4 passed the former 0.05° and 1 deg²)
    assert loop_width_deg(d, a, m) < 1e-6
    assert loop_area_deg2(d, a, m) < 1e-2


def test_no_friction_stiff_wires_follow_kinematics_within_encoder_resolution():
    cfg = dataclasses.replace(
        one_joint(friction_coefficient=0.0, tendon_ea_n=2e6, backbone_stiffness_nmm_per_rad=4.0),
        motor=MotorConfig(),
        encoder=EncoderConfig(),
    )
    traj = SineTrajectory(amplitude_deg=(50.0,), offset_deg=(0.0,), phase_deg=(0.0,), periods=3)
    run = run_open_loop(cfg, 180.0, traj)
    err = np.abs(run.theta_d_deg - run.theta_deg)[run.evaluated]
    assert err.max() < cfg.encoder.resolution_deg


def test_loop_area_grows_monotonically_with_bend():
    from endoservo.plant.profiles import load_profile

    cfg = load_profile("paper").plant
    traj = SineTrajectory(periods=3)
    areas = []
    for bend in [0.0, 45.0, 90.0, 135.0, 180.0, 270.0, 360.0]:
        run = run_open_loop(cfg, bend, traj)
        areas.append([loop_area_deg2(run.theta_d_deg[:, j], run.theta_deg[:, j], run.evaluated)
                      for j in range(2)])  # fmt: skip
    areas = np.array(areas)
    assert np.all(np.diff(areas, axis=0) > 0), areas


def assert_same_trajectory(a, b):
    for name in ("theta_deg", "tension_n", "motor_deg"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_deterministic_and_resettable():
    cfg = load_profile("paper").plant  # a joint that moves (the default tendon does not)
    cmd = SineTrajectory(periods=2).sample(cfg.dt_s)[1][:6000]
    p1, p2 = TendonSheathPlant(cfg, 90.0), TendonSheathPlant(cfg, 90.0)
    a = p1.simulate(cmd)
    assert np.ptp(a.theta_deg, axis=0).min() > 10.0
    assert_same_trajectory(a, p2.simulate(cmd))
    p1.reset()
    assert_same_trajectory(a, p1.simulate(cmd))


def test_snapshot_restore_continues_exactly():
    cfg = load_profile("paper").plant  # a joint that moves (the default tendon barely does)
    cmd = SineTrajectory(periods=2).sample(cfg.dt_s)[1]
    whole = TendonSheathPlant(cfg, 180.0).simulate(cmd).theta_deg
    assert np.ptp(whole[6000:], axis=0).min() > 20.0
    p = TendonSheathPlant(cfg, 180.0)
    p.simulate(cmd[:6000])  # mid-motion: some nodes slip, tendons are stretched
    state = p.snapshot()
    assert np.any(state.slip != 0)
    p.simulate(cmd[:300] * -1.0)  # wander off
    p.restore(state)
    np.testing.assert_array_equal(p.simulate(cmd[6000:]).theta_deg, whole[6000:])
    # The snapshot is a copy, not a view of the live state.
    assert not np.shares_memory(state.y, p._y)


def test_step_equals_simulate():
    cfg = load_profile("paper").plant  # a joint that moves (the default tendon does not)
    cmd = SineTrajectory(periods=2).sample(cfg.dt_s)[1][:6000]
    ref = TendonSheathPlant(cfg, 45.0)
    whole = ref.simulate(cmd)
    assert np.ptp(whole.theta_deg, axis=0).min() > 10.0
    p = TendonSheathPlant(cfg, 45.0)
    readings = [p.step(c) for c in cmd]
    np.testing.assert_array_equal(np.array([r.theta_deg for r in readings]), whole.theta_deg)
    np.testing.assert_array_equal(np.array([r.motor_deg for r in readings]), whole.motor_deg)
    encoder = np.array([r.encoder_deg for r in readings])
    np.testing.assert_array_equal(encoder, whole.encoder_deg)
    counts = encoder / cfg.encoder.resolution_deg  # the 400-count encoder, not θ itself
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.abs(encoder - whole.theta_deg).max() <= cfg.encoder.resolution_deg / 2 + 1e-12
    assert np.abs(encoder - whole.theta_deg).max() > 0.1
    # the velocity is the backward difference of θ over one step, in deg/s
    vel = np.array([r.theta_vel_deg_s for r in readings])
    np.testing.assert_allclose(vel[1:], np.diff(whole.theta_deg, axis=0) / cfg.dt_s, atol=1e-9)
    # The same solver path step by step (fallback steps included, if any).
    assert p.solver_stats == ref.solver_stats


def test_encoder_quantises_to_400_counts():
    enc = EncoderConfig()
    assert enc.resolution_deg == pytest.approx(0.9)
    np.testing.assert_allclose(enc.quantise_deg([0.44, 0.46, -1.36]), [0.0, 0.9, -1.8])


def test_discrete_capstan_is_zero_not_negative_when_one_node_holds_the_tension():
    # c = μΦ/n = 1·4π/5 ≈ 2.5 > 2: the formula's base (1 − c/2)/(1 + c/2) is negative
    assert physics.discrete_capstan_transmission(1.0, 4.0 * math.pi, 5) == 0.0
    assert physics.discrete_capstan_transmission(1.0, 4.0 * math.pi, 6) == 0.0  # c ≈ 2.09
    c = 4.0 * math.pi / 7  # ≈ 1.80: still the formula, small and positive
    want = ((1.0 - 0.5 * c) / (1.0 + 0.5 * c)) ** 7
    assert physics.discrete_capstan_transmission(1.0, 4.0 * math.pi, 7) == pytest.approx(want)
    assert 0.0 < want < 1e-6


def _motor_run(motor: MotorConfig, theta_cmd_deg: np.ndarray):
    """Motor positions (T, 2) and their targets (T, 2) for joint commands (T,)."""
    cfg = dataclasses.replace(one_joint(), motor=motor)
    run = TendonSheathPlant(cfg, 0.0).simulate(theta_cmd_deg[:, None])
    qa, qb = motors_from_joint_deg(theta_cmd_deg, cfg.kinematics)
    return run.motor_deg[:, 0, :], np.column_stack([qa, qb]), cfg


def test_motor_position_loop_is_first_order_with_its_time_constant():
    tau = 0.004
    q, q_cmd, cfg = _motor_run(MotorConfig(counts_per_rev=0, time_constant_s=tau,
                                           max_speed_deg_s=1e6), np.full(40, 10.0))  # fmt: skip
    q0 = motors_from_joint_deg(0.0, cfg.kinematics)
    start = np.array([float(q0[0]), float(q0[1])])
    n = np.arange(1, 41)[:, None]
    want = q_cmd + (start - q_cmd) * np.exp(-n * cfg.dt_s / tau)  # 1 − e^(−t/τ) from rest
    np.testing.assert_allclose(q, want, rtol=0, atol=1e-9)
    assert np.abs(q_cmd - start).min() > 1.0  # the step moves both motors


def test_motor_rate_limit_caps_the_slope():
    vmax = 270.0
    q, q_cmd, cfg = _motor_run(MotorConfig(counts_per_rev=0, time_constant_s=0.0,
                                           max_speed_deg_s=vmax), np.full(400, 30.0))  # fmt: skip
    step = np.abs(np.diff(q, axis=0))
    assert step.max() <= vmax * cfg.dt_s + 1e-9
    moving = np.abs(q_cmd[1:] - q[:-1]) > vmax * cfg.dt_s + 1e-9  # still short of the target
    assert moving[:, 0].sum() > 10  # the cap binds for a while
    np.testing.assert_allclose(step[moving], vmax * cfg.dt_s, rtol=1e-12)
    np.testing.assert_allclose(q[-1], q_cmd[-1], atol=1e-9)  # and then the motor arrives


def test_motor_holds_whole_counts():
    motor = MotorConfig(counts_per_rev=4096, time_constant_s=0.0, max_speed_deg_s=1e6)
    theta = np.linspace(0.0, 3.0, 300)
    q, q_cmd, _ = _motor_run(motor, theta)
    counts = q / motor.resolution_deg
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    np.testing.assert_allclose(q, np.round(q_cmd / motor.resolution_deg) * motor.resolution_deg,
                               atol=1e-9)  # fmt: skip
    assert np.abs(q - q_cmd).max() > 0.3 * motor.resolution_deg  # not just the command


@pytest.mark.parametrize("damping", [0.05, 0.2])
def test_joint_damping_relaxes_a_step_by_implicit_euler(damping):
    """Without friction the joint is a spring K and a damper c solved implicitly (c/dt), so
    after a small step its distance to equilibrium shrinks by r = (c/dt)/(K + c/dt) per
    step: geometric, with (1/r − 1)·c = K·dt the same for every c."""
    cfg = one_joint(
        friction_coefficient=0.0,
        tendon_ea_n=6000.0,
        backbone_stiffness_nmm_per_rad=4.0,
        joint_damping_nmms_per_rad=damping,
    )
    cmd = np.r_[np.zeros(5), np.full(3000, 1.0)][:, None]
    theta = TendonSheathPlant(cfg, 90.0).simulate(cmd).theta_deg[:, 0]
    rest = theta[-1]
    assert abs(theta[-2] - rest) < 1e-12  # settled
    e = rest - theta[4:30]  # from the last tick before the step
    r = e[1:] / e[:-1]
    np.testing.assert_allclose(r, r[0], rtol=1e-4)  # measured: 1.1e-5
    undamped = one_joint(friction_coefficient=0.0, tendon_ea_n=6000.0,
                         backbone_stiffness_nmm_per_rad=4.0)  # fmt: skip
    theta0 = TendonSheathPlant(undamped, 90.0).simulate(cmd).theta_deg[:, 0]
    # c = 0: there in one step, but for the geometry linearised about the previous angle
    assert theta0[5] == pytest.approx(rest, abs=1e-4) and e[1] > 0.3 * rest
    # K·dt, whatever the damping. K at θ = 0: the backbone spring, plus both wires' axial
    # stiffness EA/L on the lever arm d, plus the pretension acting on R − B:
    # 4 + 2·(6000/1000)·1.5² + 5·(2.5 − 1) = 38.5 N·mm/rad (measured to 2.4e-5)
    t, k = cfg.tendon, cfg.kinematics
    stiffness = (t.backbone_stiffness_nmm_per_rad
                 + 2.0 * t.tendon_ea_n / t.tendon_length_mm * k.hole_offset_mm**2
                 + t.pretension_n * (k.rolling_radius_mm - k.hole_height_mm))  # fmt: skip
    assert stiffness == pytest.approx(38.5)
    assert (1.0 / r[0] - 1.0) * damping == pytest.approx(stiffness * cfg.dt_s, rel=1e-4)


# Which elements are slack is part of each step's solution (physics.joint_step): a pattern
# decided once from the trial state let a node slide almost unresisted and end the step
# 11 N over its capacity on 9 % of the paper profile's steps at 90 deg.
NODE_FORCE_TOL_N = 1e-3  # the joint's geometry is linearised over one step: 1e-4 N here
SLACK_DT_TOL_DEG = 0.05


def test_every_node_ends_each_step_within_its_capstan_capacity():
    """At 270 deg the releasing tendon goes slack, and on many more steps the trial state
    (motors moved, nodes held) has an element shortened below its rest length that the
    solved step stretches again: either way every node must end the step balanced."""
    cfg = dataclasses.replace(load_profile("paper").plant, n_joints=1)
    bend = 270.0
    mu_dphi = cfg.tendon.friction_coefficient * total_bend_rad(cfg.tendon, bend)
    mu_dphi /= cfg.tendon.n_elements - 1
    sine = SineTrajectory(amplitude_deg=(50.0,), offset_deg=(0.0,), phase_deg=(0.0,), periods=2)
    _, cmd = sine.sample(cfg.dt_s)
    plant = TendonSheathPlant(cfg, bend)
    before = plant.tension_profiles_n()[0]
    worst, slack_steps = -np.inf, 0
    for c in cmd:
        plant.step(c)
        after = plant.tension_profiles_n()[0]
        capacity = mu_dphi * 0.5 * (before[:, 1:] + before[:, :-1])  # the step's start
        worst = max(worst, float((np.abs(np.diff(after, axis=1)) - capacity).max()))
        slack_steps += bool((after == 0.0).any())
        before = after
    assert slack_steps > 100  # steps that end with a slack element
    assert worst < NODE_FORCE_TOL_N  # 7.5 N with the slack pattern of the trial state


def test_a_long_step_that_slackens_a_tendon_lands_on_the_same_equilibrium():
    """A frictionless, stiff joint ramped to 60 deg: one 10 ms step releases more wire than
    the pretension holds, which must not let the joint overshoot (it did, by 8 deg)."""
    ideal = MotorConfig(counts_per_rev=0, time_constant_s=0.0, max_speed_deg_s=1e6)
    tendon = TendonSheathParams(
        friction_coefficient=0.0,
        tendon_ea_n=2e4,
        pretension_n=5.0,
        backbone_stiffness_nmm_per_rad=1.0,
        joint_damping_nmms_per_rad=0.0,
    )
    end = {}
    for dt in (0.001, 0.01):
        cfg = PlantConfig(tendon=tendon, motor=ideal, n_joints=1, dt_s=dt)
        n = round(1.0 / dt)
        cmd = np.concatenate([np.linspace(0.0, 60.0, n), np.full(n, 60.0)])[:, None]
        theta = TendonSheathPlant(cfg, 0.0).simulate(cmd).theta_deg[:, 0]
        end[dt] = (theta[n - 1], theta[-1])
    assert end[0.01][0] == pytest.approx(end[0.001][0], abs=SLACK_DT_TOL_DEG)
    assert end[0.01][1] == pytest.approx(end[0.001][1], abs=SLACK_DT_TOL_DEG)


def test_undamped_plant_converges_at_first_order_in_the_step():
    base = dataclasses.replace(load_profile("paper").plant, n_joints=1)
    cfg = dataclasses.replace(
        base,
        motor=MotorConfig(counts_per_rev=0, time_constant_s=0.0, max_speed_deg_s=1e5),
        tendon=dataclasses.replace(
            base.tendon, joint_damping_nmms_per_rad=0.0, sheath_damping_ns_per_mm=0.0
        ),
    )
    sine = SineTrajectory(amplitude_deg=(50.0,), offset_deg=(0.0,), phase_deg=(0.0,), periods=2)
    t_ref = np.arange(5.0, 10.0, 0.002)
    theta = {}
    for dt in (0.002, 0.001, 0.00025):
        t, cmd = sine.sample(dt)
        run = TendonSheathPlant(dataclasses.replace(cfg, dt_s=dt), 180.0).simulate(cmd)
        theta[dt] = np.interp(t_ref, t, run.theta_deg[:, 0])
    err = {dt: np.abs(theta[dt] - theta[0.00025]).max() for dt in (0.002, 0.001)}
    assert err[0.001] < SLACK_DT_TOL_DEG  # 0.011 deg; 1.4 deg with the slack decided once
    assert 1.5 < err[0.002] / err[0.001] < 4.0  # 2.0: first order
