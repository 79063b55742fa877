"""Non-periodic master trajectories: a simulated tele-operator, and recorded master CSVs.

``teleop_trajectory``
    What a surgeon's hand on the master device might do: a sum of sinusoids with random,
    incommensurate frequencies in [``min_frequency_hz``, ``max_frequency_hz``] (≤ 0.5 Hz by
    default), amplitudes ∝ 1/f (slow motions dominate, as for a hand), random phases; each
    joint is scaled into its range (less a margin) and blended in from rest at 0° over
    ``blend_s`` with a raised cosine, as the reference sine is. Seeded and deterministic.
``load_master_csv``
    A recorded master trajectory, ``t_s,theta1_deg,theta2_deg``, linearly resampled onto
    the control grid.

Both return ``(t_s (T,), theta_d_deg (T, 2))`` with ``t_s = dt_s·(1..T)``, the layout
:func:`~endoservo.experiments.closed_loop.run_closed_loop` takes.

``master_trajectory``, ``discard_s``
    A trial's master by name (``sine``, ``teleop`` or a CSV path, as ``endoservo
    experiment --trajectory`` takes it), and the lead-in a trial's metrics leave out.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError, check_int, check_positive, check_range
from endoservo.experiments.trajectories import (
    THETA1_RANGE_DEG,
    THETA2_RANGE_DEG,
    SineTrajectory,
)

FloatArray = NDArray[np.float64]

#: The joint ranges of the paper's experiments (deg): θ1, then θ2.
DEFAULT_RANGES_DEG: tuple[tuple[float, float], ...] = (THETA1_RANGE_DEG, THETA2_RANGE_DEG)
#: The header a master CSV must have.
MASTER_CSV_COLUMNS = ("t_s", "theta1_deg", "theta2_deg")
#: Masters by name; anything else names a CSV file.
NAMED_MASTERS = ("sine", "teleop")
#: Seconds discarded at the start of a teleoperation or CSV trajectory (one reference period).
DISCARD_S = 5.0
#: Duration of the built-in teleoperation trajectory, s.
TELEOP_DURATION_S = 35.0
#: Shortest master CSV an experiment replays, s: 30 camera frames at the default 30 Hz.
#: A shorter trial has too few frames and reversals for its metrics to mean anything.
MIN_CSV_SPAN_S = 1.0


def _check_ranges(ranges: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    try:
        out = [(float(lo), float(hi)) for lo, hi in ranges]
    except (TypeError, ValueError, OverflowError):
        raise EndoservoError(
            f"ranges={ranges!r} must be ((low, high) per joint) in deg, finite numbers"
        ) from None
    if not 1 <= len(out) <= 2:
        raise EndoservoError(f"ranges has {len(out)} joints; valid: 1 or 2")
    for j, (lo, hi) in enumerate(out):
        check_range(f"ranges[{j}] low", lo, -90.0, 90.0, " deg")
        check_range(f"ranges[{j}] high", hi, -90.0, 90.0, " deg")
        if not lo < hi:
            raise EndoservoError(f"ranges[{j}]=({lo:g}, {hi:g}); valid: low < high")
    return out


def teleop_trajectory(
    duration_s: float,
    dt_s: float = 0.001,
    seed: int = 0,
    ranges: Sequence[Sequence[float]] = DEFAULT_RANGES_DEG,
    *,
    min_frequency_hz: float = 0.03,
    max_frequency_hz: float = 0.5,
    n_components: int = 6,
    margin: float = 0.05,
    blend_s: float = 2.0,
) -> tuple[FloatArray, FloatArray]:
    """A smooth, non-periodic, band-limited master trajectory within the joint ranges.

    Parameters
    ----------
    duration_s
        Length (s), > 0.
    dt_s
        Sample period (s): the control period.
    seed
        Seeds frequencies, amplitudes and phases (an integer >= 0).
    ranges
        ``(low, high)`` per joint, deg; default θ1 ∈ [−5, 50], θ2 ∈ [−50, 50].
    min_frequency_hz, max_frequency_hz
        The band of the components (Hz); the signal has no content above the maximum
        apart from the short blend-in.
    n_components
        Sinusoids per joint.
    margin
        Fraction of each range kept free at both ends.
    blend_s
        Raised-cosine blend-in from the rest angle (0°, or the nearest range end) (s).

    Returns
    -------
    t_s, theta_d_deg
        Times (T,), s, and angles (T, J), deg.
    """
    dur = check_positive("duration_s", duration_s)
    dt = check_range("dt_s", dt_s, 1e-5, 0.05, " s")
    rng = np.random.default_rng(check_int("seed", seed, 0))
    rngs = _check_ranges(ranges)
    f_hi = check_range("max_frequency_hz", max_frequency_hz, 1e-3, 10.0, " Hz")
    f_lo = check_range("min_frequency_hz", min_frequency_hz, 1e-4, f_hi, " Hz")
    n = check_int("n_components", n_components, 1, 100)
    mar = check_range("margin", margin, 0.0, 0.45)
    blend = check_range("blend_s", blend_s, 0.0, 1e4, " s")
    steps = max(round(dur / dt), 1)
    t = dt * np.arange(1, steps + 1)
    out = np.empty((steps, len(rngs)))
    for j, (lo, hi) in enumerate(rngs):
        f = rng.uniform(f_lo, f_hi, n)
        amp = (1.0 / f) * rng.uniform(0.5, 1.0, n)
        phase = rng.uniform(0.0, 2.0 * np.pi, n)
        s = np.sin(2.0 * np.pi * t[:, None] * f + phase) @ amp
        span = s.max() - s.min()
        unit = (s - s.min()) / span if span > 0 else np.full_like(s, 0.5)
        a, b = lo + mar * (hi - lo), hi - mar * (hi - lo)
        rest = min(max(0.0, lo), hi)
        w = np.where(t < blend, 0.5 * (1.0 - np.cos(np.pi * t / blend)), 1.0) if blend else 1.0
        out[:, j] = rest + w * (a + (b - a) * unit - rest)
    return t, out


#: Longest master CSV replayed (s): one hour, 3.6 M control ticks at 1 kHz.
MAX_MASTER_SPAN_S = 3600.0


def load_master_csv(
    path: str | Path,
    dt_s: float = 0.001,
    ranges: Sequence[Sequence[float]] = DEFAULT_RANGES_DEG,
) -> tuple[FloatArray, FloatArray]:
    """Read a recorded master trajectory and resample it onto the control grid.

    Parameters
    ----------
    path
        A CSV with the header ``t_s,theta1_deg,theta2_deg``; time strictly increasing.
    dt_s
        Control period (s) to resample to (linear interpolation).
    ranges
        The joint ranges every angle must lie in (deg).

    Returns
    -------
    t_s, theta_d_deg
        ``t_s = dt_s·(1..T)`` relative to the file's first time, and (T, 2) angles, deg.

    Raises
    ------
    EndoservoError
        If the file is missing or unreadable, its header differs, a cell is not a finite
        number, time does not strictly increase, an angle is out of range, or it spans
        less than one control period or more than :data:`MAX_MASTER_SPAN_S`. The message
        names the row and column.
    """
    p = Path(path)
    dt = check_range("dt_s", dt_s, 1e-5, 0.05, " s")
    rngs = _check_ranges(ranges)
    if len(rngs) != 2:
        raise EndoservoError("ranges must give (low, high) for both joints of a master CSV")
    if not p.is_file():
        raise EndoservoError(f"master CSV {str(p)!r} does not exist or is not a file")
    try:
        # utf-8-sig: a spreadsheet's "CSV UTF-8" export starts with a byte-order mark
        with p.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = tuple(h.strip() for h in next(reader, []))
            # each row with the file line it ends on (the header is line 1)
            numbered = [(reader.line_num, r) for r in reader if r and any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise EndoservoError(f"master CSV {p.name!r} could not be read: {exc}") from None
    if header != MASTER_CSV_COLUMNS:
        raise EndoservoError(
            f"master CSV {p.name!r} has header {list(header)}; "
            f"valid: {','.join(MASTER_CSV_COLUMNS)}"
        )
    lines = [line for line, _ in numbered]
    values = np.empty((len(numbered), 3))
    for r, (line, row) in enumerate(numbered):
        if len(row) != 3:
            raise EndoservoError(f"master CSV {p.name!r}, line {line}: {len(row)} cells; valid: 3")
        for c, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                v = float("nan")
            if not np.isfinite(v):
                raise EndoservoError(
                    f"master CSV {p.name!r}, line {line}, column "
                    f"{MASTER_CSV_COLUMNS[c]!r}: {cell.strip()!r} is not a finite number"
                )
            values[r, c] = v
    if len(values) < 2:
        raise EndoservoError(f"master CSV {p.name!r} has {len(values)} data rows; valid: >= 2")
    t = values[:, 0]
    bad_t = np.flatnonzero(np.diff(t) <= 0.0)
    if bad_t.size:
        r = int(bad_t[0]) + 1
        raise EndoservoError(
            f"master CSV {p.name!r}, line {lines[r]}: t_s={t[r]:g} does not increase "
            f"(previous {t[r - 1]:g}); valid: strictly increasing time"
        )
    for j, (lo, hi) in enumerate(rngs):
        col = values[:, j + 1]
        out = np.flatnonzero((col < lo) | (col > hi))
        if out.size:
            r = int(out[0])
            raise EndoservoError(
                f"master CSV {p.name!r}, line {lines[r]}: {MASTER_CSV_COLUMNS[j + 1]}="
                f"{col[r]:g} is out of range; valid: {lo:g} to {hi:g} deg"
            )
    span = t[-1] - t[0]
    if span > MAX_MASTER_SPAN_S:  # before the grid is allocated
        raise EndoservoError(
            f"master CSV {p.name!r} spans {span:g} s; valid: at most {MAX_MASTER_SPAN_S:g} s"
        )
    steps = int(np.floor(span / dt + 1e-9))
    if steps < 1:
        raise EndoservoError(
            f"master CSV {p.name!r} spans {span:g} s; valid: at least dt_s={dt:g} s"
        )
    t_out = dt * np.arange(1, steps + 1)
    theta = np.column_stack([np.interp(t[0] + t_out, t, values[:, j]) for j in (1, 2)])
    return t_out, theta


def check_master_spec(spec: str, name: str = "trajectory") -> str:
    """Raise unless ``spec`` is a named master (:data:`NAMED_MASTERS`) or an existing file;
    ``name`` names the parameter in the message."""
    if spec not in NAMED_MASTERS and not Path(spec).is_file():
        raise EndoservoError(
            f"{name}={spec!r} is neither sine, teleop nor an existing file; "
            "valid: sine, teleop, or the path of a CSV t_s,theta1_deg,theta2_deg"
        )
    return spec


def master_trajectory(
    spec: str, dt_s: float, seed: int = 0, *, name: str = "trajectory"
) -> SineTrajectory | tuple[FloatArray, FloatArray]:
    """A trial's master trajectory by name.

    Parameters
    ----------
    spec
        ``sine``: the reference sine (7 periods); ``teleop``: :func:`teleop_trajectory`
        over :data:`TELEOP_DURATION_S`; anything else: the path of a master CSV
        (:func:`load_master_csv`) of at least :data:`MIN_CSV_SPAN_S`.
    dt_s
        Control period (s).
    seed
        Seeds the teleoperation trajectory.
    name
        The parameter's name in error messages (``--trajectory`` on the command line).

    Raises
    ------
    EndoservoError
        If ``spec`` is neither a named master nor an existing file, or the CSV is invalid
        or too short.
    """
    check_master_spec(spec, name)
    if spec == "sine":
        return SineTrajectory()
    if spec == "teleop":
        return teleop_trajectory(TELEOP_DURATION_S, dt_s, seed)
    t_s, theta_d = load_master_csv(Path(spec), dt_s)
    if t_s[-1] < MIN_CSV_SPAN_S - 1e-9:
        raise EndoservoError(
            f"{name}={spec!r} spans {t_s[-1]:g} s; valid: a master CSV "
            f"of at least {MIN_CSV_SPAN_S:g} s"
        )
    return t_s, theta_d


def discard_s(master: SineTrajectory | tuple[FloatArray, FloatArray]) -> float:
    """Seconds at the start of a trial on ``master`` that its metrics leave out (s).

    A sine's first period (its blend-in from rest); for a sampled master ``(t_s, θ_d)``,
    :data:`DISCARD_S`, but at most a fifth of a shorter one.
    """
    if isinstance(master, SineTrajectory):
        return master.period_s
    t_s = np.asarray(master[0], dtype=np.float64)
    return min(DISCARD_S, 0.2 * float(t_s[-1]))
