"""Master trajectories: the simulated tele-operator and recorded master CSVs."""

from __future__ import annotations

import numpy as np
import pytest

from endoservo.errors import EndoservoError
from endoservo.experiments.master import load_master_csv, teleop_trajectory
from endoservo.experiments.trajectories import SineTrajectory

#: Fraction of the signal's energy allowed above the band (the blend-in leaks a little).
MAX_OUT_OF_BAND_ENERGY = 0.02


def test_teleop_is_seeded_smooth_band_limited_and_within_range():
    t, th = teleop_trajectory(60.0, 0.001, seed=4)
    assert th.shape == (60_000, 2) and t[0] == pytest.approx(0.001)
    _, th2 = teleop_trajectory(60.0, 0.001, seed=4)
    np.testing.assert_array_equal(th, th2)
    assert not np.allclose(th, teleop_trajectory(60.0, 0.001, seed=5)[1])
    assert (th[:, 0] >= -5).all() and (th[:, 0] <= 50).all()
    assert (th[:, 1] >= -50).all() and (th[:, 1] <= 50).all()
    assert np.abs(th[0]).max() < 1e-3  # from rest at 0
    spec = np.abs(np.fft.rfft(th - th.mean(axis=0), axis=0)) ** 2
    freq = np.fft.rfftfreq(len(t), 0.001)
    assert (spec[freq > 0.55].sum(axis=0) / spec.sum(axis=0) < MAX_OUT_OF_BAND_ENERGY).all()
    # non-periodic: the later half is not a repeat of the first
    half = len(t) // 2
    assert np.abs(th[:half] - th[half : 2 * half]).max() > 5.0


def test_teleop_rejects_bad_arguments():
    with pytest.raises(EndoservoError, match="duration_s"):
        teleop_trajectory(0.0)
    with pytest.raises(EndoservoError, match="low < high"):
        teleop_trajectory(5.0, ranges=((10.0, 0.0), (-50.0, 50.0)))
    with pytest.raises(EndoservoError, match="max_frequency_hz"):
        teleop_trajectory(5.0, max_frequency_hz=0.0)


def test_sine_rejects_bad_arguments():
    ok = {"amplitude_deg": (30.0,), "offset_deg": (0.0,), "phase_deg": (0.0,)}
    cases = (
        ({**ok, "phase_deg": (float("nan"),)}, r"phase_deg=nan is not finite"),
        ({**ok, "amplitude_deg": 30.0}, r"amplitude_deg=30.0 is not a sequence"),
    )
    for kwargs, match in cases:
        with pytest.raises(EndoservoError, match=match):
            SineTrajectory(**kwargs)
    for dt in (0.0, -1e-3, float("nan")):
        with pytest.raises(EndoservoError, match=r"dt_s=.* (s is out of range|is not finite)"):
            SineTrajectory(**ok).sample(dt)


def write(tmp_path, text: str):
    p = tmp_path / "master.csv"
    p.write_text(text, encoding="utf-8")
    return p


def test_master_csv_is_resampled_onto_the_control_grid(tmp_path):
    p = write(tmp_path, "t_s,theta1_deg,theta2_deg\n10.0,0,0\n10.1,10,-20\n10.3,10,20\n")
    t, th = load_master_csv(p, dt_s=0.01)
    np.testing.assert_allclose(t, 0.01 * np.arange(1, 31))
    np.testing.assert_allclose(th[4], [5.0, -10.0])  # t = 0.05 s after the start
    np.testing.assert_allclose(th[-1], [10.0, 20.0])


def test_a_spreadsheet_csv_with_a_byte_order_mark_reads_as_without(tmp_path):
    text = "t_s,theta1_deg,theta2_deg\n0,0,0\n0.1,10,-20\n"
    plain = load_master_csv(write(tmp_path, text), dt_s=0.01)
    p = tmp_path / "excel.csv"
    p.write_text(text, encoding="utf-8-sig")  # "CSV UTF-8" as spreadsheets export it
    assert p.read_bytes().startswith(b"\xef\xbb\xbf")
    bom = load_master_csv(p, dt_s=0.01)
    np.testing.assert_array_equal(bom[0], plain[0])
    np.testing.assert_array_equal(bom[1], plain[1])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("time,theta1_deg,theta2_deg\n0,0,0\n1,0,0\n", "header"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n1,0,0\n0.5,0,0\n", "line 4: t_s=0.5 does not increase"),
        # line numbers are the file's, blank lines included
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n\n1,0,0\n0.5,0,0\n", "line 5: t_s=0.5 does not"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n\n1,abc,0\n", "line 4, column 'theta1_deg'"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n0,1,1\n", "does not increase"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n1,0,60\n", "line 3: theta2_deg=60 is out of range"),
        ("t_s,theta1_deg,theta2_deg\n0,-6,0\n1,0,0\n", "theta1_deg=-6 is out of range"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n1,abc,0\n", "'abc' is not a finite number"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n1,nan,0\n", "not a finite number"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n1,0\n", "2 cells"),
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n", ">= 2"),
        # refused before its 1e12-tick grid is allocated (7 TiB)
        ("t_s,theta1_deg,theta2_deg\n0,0,0\n1e9,10,10\n", "spans 1e.09 s; valid: at most 3600 s"),
    ],
)
def test_bad_master_csv_is_rejected_with_a_clear_error(tmp_path, text, match):
    with pytest.raises(EndoservoError, match=match):
        load_master_csv(write(tmp_path, text))


def test_missing_master_csv(tmp_path):
    with pytest.raises(EndoservoError, match="does not exist"):
        load_master_csv(tmp_path / "nope.csv")


@pytest.mark.parametrize("n", [0, 3, -1, 2.0])
def test_reference_sine_names_a_joint_count_it_has_no_sine_for(n):
    from endoservo.experiments.trajectories import reference_sine

    with pytest.raises(EndoservoError, match=f"n_joints={n!r}"):
        reference_sine(n)


def test_teleop_keeps_its_margin_and_starts_from_the_nearest_range_end():
    t, th = teleop_trajectory(60.0, 0.001, seed=4)
    for j, (lo, hi) in enumerate(((-5.0, 50.0), (-50.0, 50.0))):
        a, b = lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo)
        assert th[:, j].min() == pytest.approx(a, abs=1e-9) or th[:, j].min() > a
        assert th[:, j].min() >= a - 1e-9 and th[:, j].max() <= b + 1e-9
        assert th[t >= 2.0, j].max() == pytest.approx(b, abs=1e-6)
    t, th = teleop_trajectory(10.0, 0.001, seed=1, ranges=((10.0, 40.0), (-50.0, 50.0)))
    assert th[0, 0] == pytest.approx(10.0, abs=1e-3)  # rest: the range end nearest 0
    assert th[:, 0].min() >= 10.0


def test_teleop_refuses_a_degenerate_range_and_three_joints():
    with pytest.raises(EndoservoError, match="low < high"):
        teleop_trajectory(5.0, ranges=((10.0, 10.0), (-50.0, 50.0)))
    with pytest.raises(EndoservoError, match="valid: 1 or 2"):
        teleop_trajectory(5.0, ranges=((0.0, 1.0),) * 3)


def test_master_csv_range_ends_are_valid_and_the_last_tick_is_kept(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("t_s,theta1_deg,theta2_deg\n0,-5,-50\n0.29,50,50\n")
    t, th = load_master_csv(p, dt_s=0.01)  # 0.29/0.01 = 28.999999999999996
    assert len(t) == 29 and t[-1] == pytest.approx(0.29)
    np.testing.assert_allclose(th[-1], [50.0, 50.0])


def test_sine_sample_closed_form():
    tr = SineTrajectory(
        amplitude_deg=(30.0,), offset_deg=(10.0,), phase_deg=(90.0,), frequency_hz=0.5, periods=3
    )
    t, th = tr.sample(0.01)
    np.testing.assert_allclose(t, 0.01 * np.arange(1, 601))
    w = np.where(t < 2.0, 0.5 * (1 - np.cos(np.pi * t / 2.0)), 1.0)
    np.testing.assert_allclose(th[:, 0], w * (10.0 + 30.0 * np.cos(np.pi * t)), atol=1e-12)


def test_sine_refuses_a_range_beyond_90():
    with pytest.raises(EndoservoError, match="reaches 95"):
        SineTrajectory(amplitude_deg=(50.0,), offset_deg=(45.0,), phase_deg=(0.0,))


def test_a_master_by_name_is_the_sine_the_teleoperator_or_the_csv(tmp_path):
    from endoservo.experiments.master import TELEOP_DURATION_S, master_trajectory

    assert master_trajectory("sine", 0.001) == SineTrajectory()
    t, th = master_trajectory("teleop", 0.001, seed=3)
    t_ref, th_ref = teleop_trajectory(TELEOP_DURATION_S, 0.001, 3)
    np.testing.assert_array_equal(t, t_ref)
    np.testing.assert_array_equal(th, th_ref)
    path = tmp_path / "m.csv"
    path.write_text("t_s,theta1_deg,theta2_deg\n0,0,0\n2,10,-10\n", encoding="utf-8")
    t, th = master_trajectory(str(path), 0.001)
    assert t[-1] == pytest.approx(2.0) and th[-1] == pytest.approx([10.0, -10.0])


def test_a_master_by_name_names_the_parameter_in_its_errors(tmp_path):
    from endoservo.experiments.master import check_master_spec, master_trajectory

    with pytest.raises(EndoservoError, match=r"--trajectory='sin' is neither sine, teleop nor"):
        master_trajectory("sin", 0.001, name="--trajectory")
    with pytest.raises(EndoservoError, match=r"^trajectory='sin' is neither"):
        check_master_spec("sin")
    short = tmp_path / "short.csv"
    short.write_text("t_s,theta1_deg,theta2_deg\n0,0,0\n0.5,1,1\n", encoding="utf-8")
    with pytest.raises(EndoservoError, match=r"master='.*short.csv' spans 0.5 s; valid: .* 1 s"):
        master_trajectory(str(short), 0.001, name="master")


def test_the_metrics_lead_in_is_the_sines_first_period_or_five_seconds_at_most():
    from endoservo.experiments.master import DISCARD_S, discard_s

    assert discard_s(SineTrajectory()) == SineTrajectory().period_s == 5.0
    assert discard_s(SineTrajectory(frequency_hz=0.5)) == 2.0  # the master's own period
    assert discard_s(teleop_trajectory(35.0, 0.001, 0)) == DISCARD_S == 5.0
    t = 0.001 * np.arange(1, 10_001)  # a 10 s CSV master: a fifth of it
    assert discard_s((t, np.zeros((t.size, 2)))) == pytest.approx(2.0)
