"""Identification recovers known parameters; Bouc–Wen against its small-signal closed form."""

import dataclasses
import itertools
import warnings

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.plant.boucwen import BoucWenParams, BoucWenPlant, _integrate, bouc_wen_response
from endoservo.plant.config import PlantConfig, TendonSheathParams
from endoservo.plant.fit import (
    PHYSICS_BOUNDS,
    evaluate_physics,
    fit_bouc_wen,
    fit_physics,
    simulate_recording,
)
from endoservo.plant.profiles import load_profile
from endoservo.plant.recordings import Recording
from endoservo.plant.tsm import Plant, TendonSheathPlant

#: The recordings are the model's own noise-free output: the fits recover the truth to
#: about 1e-10 (parameters and RMSE in degrees), so 1e-6 leaves four orders of margin.
RECOVERY_REL_TOL = 1e-6
RECOVERY_RMSE_DEG = 1e-6


def synthetic_recording(cfg: PlantConfig, bend: float, name: str) -> Recording:
    t = 0.025 * np.arange(1, 161)  # 4 s at 40 Hz, like the bench logger
    desired = 40.0 * np.sin(2 * np.pi * 0.5 * t)
    stub = Recording(name, t, desired, np.zeros_like(t))
    return Recording(name, t, desired, simulate_recording(cfg, stub, bend))


def test_fit_recovers_shared_parameters_from_two_bends():
    truth = PlantConfig(
        tendon=TendonSheathParams(
            friction_coefficient=0.3, routing_bend_deg=120.0, tendon_ea_n=8000.0, n_elements=12
        ),
        n_joints=1,
    )
    recs = [synthetic_recording(truth, b, f"b{b:.0f}") for b in (0.0, 180.0)]
    start = dataclasses.replace(
        truth,
        tendon=dataclasses.replace(truth.tendon, friction_coefficient=0.15, routing_bend_deg=60.0),
    )
    result = fit_physics(
        recs,
        [0.0, 180.0],
        start,
        parameters=("friction_coefficient", "routing_bend_deg"),
        global_samples=0,
        local_starts=1,
    )
    assert result.config.tendon.friction_coefficient == pytest.approx(0.3, rel=RECOVERY_REL_TOL)
    assert result.config.tendon.routing_bend_deg == pytest.approx(120.0, rel=RECOVERY_REL_TOL)
    assert max(f.rmse_deg for f in result.fits) < RECOVERY_RMSE_DEG


def test_fit_from_its_default_start_recovers_all_six_parameters():
    """A user's fit with every default: the `recorded` profile's physics, four bends, 12.7 s
    each. From ``PlantConfig()`` the same search stopped at RMSE 2.8-5.4 deg."""
    truth = dataclasses.replace(load_profile("recorded").plant, n_joints=1)
    bends = [0.0, 90.0, 180.0, 270.0]
    t = 0.025 * np.arange(509)
    desired = 60.0 * np.sin(t)
    stub = Recording("stub", t, desired, np.zeros_like(t))
    recs = [Recording(f"b{b:.0f}", t, desired, simulate_recording(truth, stub, b)) for b in bends]
    result = fit_physics(recs, bends)
    for name in PHYSICS_BOUNDS:
        fitted, true = getattr(result.config.tendon, name), getattr(truth.tendon, name)
        assert fitted == pytest.approx(true, rel=RECOVERY_REL_TOL), name
    assert max(f.rmse_deg for f in result.fits) < RECOVERY_RMSE_DEG


def test_fit_input_errors():
    rec = Recording("r", np.arange(10.0), np.zeros(10), np.zeros(10))
    with pytest.raises(EndoservoError, match="one bend per recording"):
        fit_physics([rec], [0.0, 90.0])
    with pytest.raises(EndoservoError, match=r"parameters=\['mu'\] invalid"):
        fit_physics([rec], [0.0], parameters=("mu",))
    with pytest.raises(EndoservoError, match="bend_deg=-5"):
        fit_physics([rec], [-5.0])
    # refused before any simulation, not by SciPy after the global search
    with pytest.raises(EndoservoError, match="max_evaluations=0 is out of range"):
        fit_physics([rec], [0.0], max_evaluations=0)
    with pytest.raises(EndoservoError, match="max_evaluations=0 is out of range"):
        fit_bouc_wen(rec, 0.0, max_evaluations=0)
    with pytest.raises(EndoservoError, match="max_evaluations=10001 is out of range"):
        fit_bouc_wen(rec, 0.0, max_evaluations=10001)
    with pytest.raises(EndoservoError, match=r"dt_s=0\.0 s is out of range"):
        fit_bouc_wen(rec, 0.0, dt_s=0.0)
    with pytest.raises(EndoservoError, match="one bend per recording"):
        evaluate_physics(PlantConfig(), [rec], [0.0, 90.0])
    short = Recording("short", 1e-5 * np.arange(10.0), np.zeros(10), np.zeros(10))
    with pytest.raises(EndoservoError, match=r"'short' spans 9e-05 s; valid: at least one plant"):
        simulate_recording(PlantConfig(n_joints=1), short, 0.0)


@pytest.mark.parametrize(
    ("name", "value", "valid"),
    [
        # 1e11 Sobol points: SciPy allocated them all at once (4 TiB)
        ("global_samples", 100_000_000_000, "0 to 4096"),
        ("global_samples", 4097, "0 to 4096"),
        ("local_starts", 65, "1 to 64"),
        ("max_evaluations", 10001, "1 to 10000"),
        ("seed", -1, ">= 0"),
    ],
)
def test_fit_sizes_have_an_upper_bound(name, value, valid):
    rec = Recording("r", 0.01 * np.arange(10.0), np.zeros(10), np.zeros(10))  # short: fast
    kwargs = {"global_samples": 0, "local_starts": 1, "max_evaluations": 1, name: value}
    match = rf"{name}={value} is out of range; valid: an integer {valid}"
    with pytest.raises(EndoservoError, match=match):
        fit_physics([rec], [0.0], **kwargs)


def test_a_global_search_of_any_size_warns_nothing():
    """SciPy warns that Sobol's balance needs a power of 2; the docstring says so instead."""
    t = 0.025 * np.arange(40)
    rec = Recording("r", t, 20.0 * np.sin(t), np.zeros_like(t))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = fit_physics(
            [rec], [0.0], parameters=("friction_coefficient",), global_samples=3,
            local_starts=1, max_evaluations=1,
        )  # fmt: skip
    assert result.evaluations >= 3


def test_bouc_wen_small_signal_gain():
    # Far from saturation |h|^n ≈ 0, so h ≈ A·θ_d and θ_out ≈ (α − β_s·A)·θ_d.
    p = BoucWenParams()
    th = np.linspace(0.0, 0.5, 200)
    out, h = bouc_wen_response(th, p)
    np.testing.assert_allclose(h, p.a * th, rtol=1e-3)
    np.testing.assert_allclose(out[1:], (p.alpha - p.beta_s * p.a) * th[1:], rtol=1e-3)


def test_bouc_wen_saturates_where_derivative_vanishes():
    # Loading with h > 0: dh/dθ = A − (β + γ)h^n = 0 at h* = (A/(β+γ))^(1/n).
    p = BoucWenParams()
    _, h = bouc_wen_response(np.linspace(0.0, 60.0, 6000), p)
    assert h[-1] == pytest.approx((p.a / (p.beta + p.gamma)) ** (1 / p.n), rel=1e-3)


@pytest.mark.parametrize("jump_deg", [3.0, 6.0, 60.0, -90.0])
def test_bouc_wen_jump_equals_a_fine_ramp_and_never_passes_saturation(jump_deg):
    # The model is rate independent: one command jump and a ramp over the same angles end
    # in the same state. With the authors' n ≈ 8.4 the equation is stiff near saturation;
    # 4 plain explicit sub-steps overshot h* from a 3° jump and overflowed to inf from 6°.
    p = BoucWenParams()
    h_sat = (p.a / (p.beta + p.gamma)) ** (1 / p.n)
    out_jump, h_jump = bouc_wen_response(np.array([jump_deg, 0.0, jump_deg]), p)
    ramp = np.linspace(0.0, jump_deg, 200_001)[1:]
    ramp = np.concatenate([ramp, ramp[::-1][1:], [0.0], ramp])
    out_ramp, h_ramp = bouc_wen_response(ramp, p)
    assert np.all(np.isfinite(out_jump)) and np.all(np.abs(h_jump) <= h_sat * (1 + 1e-12))
    # measured: |Δh| ≤ 8e-5 (at 3°, where the jump's reversal crosses h = 0 inside one
    # piece); the 4 plain Euler sub-steps were 1.4e-2 off at 3° and inf from 6°
    assert h_jump[-1] == pytest.approx(h_ramp[-1], abs=5e-4)
    assert out_jump[-1] == pytest.approx(out_ramp[-1], abs=0.01)
    reading = BoucWenPlant().step(np.array([jump_deg, 0.0]))
    assert np.all(np.isfinite(reading.theta_deg))


def test_bouc_wen_without_saturation_diverges_instead_of_hanging():
    # β + γ < 0: loading has no h*, and dh/dθ = A + |β + γ|·h^n blows up in finite θ_d, as
    # least-squares fits may try. The integrator must end (its pieces shrink as h grows),
    # with a non-finite h that the fit's residual penalises.
    p = BoucWenParams(a=1.0, beta=0.1, gamma=-0.5, n=12.0)
    _, h = bouc_wen_response(np.linspace(0.0, 30.0, 31), p)
    assert not np.isfinite(h[-1])
    assert np.isfinite(h[:2]).all()  # at 0° and 1° in, still finite


def test_bouc_wen_with_cancelling_beta_and_gamma_takes_few_pieces_and_stays_accurate():
    # β ≈ −γ, where a least-squares fit of a short recording wandered: loading is mild
    # (β + γ ≈ 0.0015) and unloading stiff (γ − β ≈ −11). Bounding the stiffness of both
    # directions by |β| + |γ| cut every loading sub-step into thousands of pieces (measured:
    # 7276 per tick here, against 1.8 with each direction's own coefficient), and the fit
    # ran for hours. The authors' model gives the same output either way (3.8 → 2.0 per
    # tick).
    p = BoucWenParams(a=0.52, beta=5.487, gamma=-5.4855, n=10.0, alpha=0.84, beta_s=2.1)
    th = 20.0 * np.sin(np.linspace(0.0, 4.0 * np.pi, 2000))
    h = np.empty_like(th)
    pieces = _integrate(th, 0.0, 0.0, p.as_array(), h)
    assert pieces <= 10 * th.size
    # the same path sampled 8 times more finely reaches the same states (measured: 3.0e-4)
    fine = np.interp(np.arange(8 * (th.size - 1) + 1) / 8.0, np.arange(th.size), th)
    _, h_fine = bouc_wen_response(fine, p)
    assert np.isfinite(h).all()
    np.testing.assert_allclose(h, h_fine[::8], atol=1e-3)


@pytest.mark.parametrize(
    "params",
    [dict(a=0.1, beta=10.0, gamma=10.0, n=1.0), dict(a=0.5, beta=5.0, gamma=5.0, n=0.5)],
)
def test_bouc_wen_piece_that_passes_zero_is_bounded_for_the_far_direction(params):
    # β = γ (fit_bouc_wen's second start): unloading is mild (γ − β = 0), loading stiff
    # (β + γ) and h* tiny. A piece sized for unloading passed h = 0 and ended loading far
    # beyond h*, unclamped: the first jump ended at h ≈ 0, later ones at the wrong sign.
    p = BoucWenParams(**params)
    h_sat = (p.a / (p.beta + p.gamma)) ** (1 / p.n)
    corners = [0.0, 20.0, 0.0, -20.0, 0.0, 20.0]
    _, h_jump = bouc_wen_response(np.array(corners[1:]), p)
    ramp = np.concatenate([np.linspace(a, b, 2001)[1:] for a, b in itertools.pairwise(corners)])
    _, h_ramp = bouc_wen_response(ramp, p)
    expected = h_sat * np.array([1.0, -1.0, -1.0, 1.0, 1.0])  # saturated at each corner
    np.testing.assert_allclose(h_ramp[1999::2000], expected, rtol=1e-9)
    np.testing.assert_allclose(h_jump, expected, rtol=1e-9)
    assert np.all(np.abs(h_ramp) <= h_sat * (1 + 1e-12))


def test_bouc_wen_plant_protocol_and_step_equals_simulate():
    cmd = np.stack([np.linspace(0, 30, 300), np.linspace(0, -20, 300)], axis=1)
    a = BoucWenPlant()
    assert isinstance(a, Plant) and isinstance(TendonSheathPlant(PlantConfig()), Plant)
    whole = a.simulate(cmd).theta_deg
    b = BoucWenPlant()
    steps = np.array([b.step(c).theta_deg for c in cmd])
    np.testing.assert_allclose(steps, whole, atol=1e-10)


def bouc_wen_invariants(p: BoucWenParams) -> np.ndarray:
    """What the output determines: h → λh maps (A, β, γ, β_s) to (A/λ, βλ^(n−1), γλ^(n−1),
    β_s·λ) without changing θ_out, so only α, n, β_s·A, β/γ and the saturated output
    β_s·h* = β_s·(A/(β + γ))^(1/n) are identifiable."""
    h_sat = (p.a / (p.beta + p.gamma)) ** (1.0 / p.n)
    return np.array([p.alpha, p.n, p.beta_s * p.a, p.beta / p.gamma, p.beta_s * h_sat])


def test_bouc_wen_fit_recovers_its_own_output():
    truth = BoucWenParams(a=0.05, beta=0.03, gamma=0.02, n=1.5, alpha=1.0, beta_s=10.0)
    # On the fit's time base: at rest (θ = 0) at the first sample, here t = 0 where θ_d = 0,
    # then 1 kHz steps. (Stepping the truth from before the first sample would leave a
    # residual there that no parameter can remove: 1° at 50 sin, an rmse floor of 0.064°.)
    t = 0.025 * np.arange(240)
    desired = 50.0 * np.sin(2 * np.pi * 0.25 * t)
    fine = t[0] + 0.001 * np.arange(1, round((t[-1] - t[0]) / 0.001) + 1)
    out, _ = bouc_wen_response(np.interp(fine, t, desired), truth)
    measured = np.interp(t, fine, out, left=0.0)
    fit = fit_bouc_wen(Recording("bw", t, desired, measured), 0.0)
    # The data are the model's exact output, so the truth's residual is 0 and least
    # squares converges to it quadratically: measured rmse 2e-14 deg, invariants to 4e-15.
    # Data shifted by one 1 ms step fit no better than 0.013 deg.
    assert fit.fit.rmse_deg < 1e-6
    np.testing.assert_allclose(bouc_wen_invariants(fit.params), [1.0, 1.5, 0.5, 1.5, 10.0],
                               rtol=1e-6)  # fmt: skip
    np.testing.assert_allclose(bouc_wen_invariants(truth), [1.0, 1.5, 0.5, 1.5, 10.0], rtol=1e-12)


def test_bouc_wen_plant_checks_its_arguments_and_takes_an_empty_trajectory():
    for kwargs, match in (({"n_joints": 0}, "n_joints=0 is out of range"),
                          ({"dt_s": 0.0}, r"dt_s=0\.0 s is out of range")):  # fmt: skip
        with pytest.raises(EndoservoError, match=match):
            BoucWenPlant(**kwargs)
    plant = BoucWenPlant(n_joints=1)
    plant.step(np.array([10.0]))
    empty = plant.simulate(np.zeros((0, 1)))
    assert empty.theta_deg.shape == (0, 1)
    # as for the tendon-sheath plant, an empty trajectory leaves the state alone
    np.testing.assert_array_equal(plant.step(np.array([10.0])).theta_vel_deg_s, [0.0])
