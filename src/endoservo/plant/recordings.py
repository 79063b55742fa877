"""Open-loop recordings from a tendon-sheath bench: reading, checking, resampling.

Two CSV layouts are accepted, both with one header line:

* the bench format of ``data/tsm-recordings/``
  (``t_s,desired_deg,desired_vel_deg_s,measured_deg,aux_1,...``), whose logger wrote each
  sample several times: rows with a repeated ``t_s`` are dropped (the first is kept);
* any CSV whose header holds at least ``t_s,desired_deg,measured_deg``.

The file is UTF-8, with or without a byte-order mark, and with either line ending.

A recording is one joint (1-DOF): the desired angle went through ideal kinematics with no
compensation, and the measured angle is the joint encoder's. :func:`desired_period_s` and
:func:`evaluated_mask` give the period of its desired signal and the samples after the
first period, which the fits and their metrics use.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from endoservo.errors import EndoservoError

FloatArray = NDArray[np.float64]

REQUIRED_COLUMNS = ("t_s", "desired_deg", "measured_deg")
#: A recording shorter than this many distinct samples cannot be fitted.
MIN_SAMPLES = 10
#: The longest time span a recording may cover (1 h), s: it is resampled at the plant's
#: rate (3.6 million steps at 1 kHz), and a bench run is minutes long.
MAX_DURATION_S = 3600.0
#: The largest commanded angle's magnitude, deg (the joint's range).
MAX_DESIRED_DEG = 90.0
#: The largest plausible measured angle's magnitude, deg: beyond it the encoder's reading
#: is a logging error, not a joint angle.
MAX_MEASURED_DEG = 180.0


@dataclass(frozen=True)
class Recording:
    """One open-loop recording of one joint.

    Attributes
    ----------
    name
        The file name.
    t_s
        Sample times (T,), s, strictly increasing, starting anywhere.
    desired_deg
        Desired (commanded) joint angle (T,), deg.
    measured_deg
        Measured joint angle (T,), deg.
    """

    name: str
    t_s: FloatArray
    desired_deg: FloatArray
    measured_deg: FloatArray

    @property
    def duration_s(self) -> float:
        """Length of the recording (s)."""
        return float(self.t_s[-1] - self.t_s[0])


def load_recording(path: str | Path) -> Recording:
    """Read and check a recording CSV.

    Raises
    ------
    EndoservoError
        If the file is missing or unreadable, lacks a required column, holds a value that
        is not a finite number, has time going backwards, has fewer than
        :data:`MIN_SAMPLES` samples or spans more than :data:`MAX_DURATION_S`, commands an
        angle beyond ±:data:`MAX_DESIRED_DEG` or measures one beyond
        ±:data:`MAX_MEASURED_DEG`. The message names the file, its line or column, and
        what is valid.
    """
    p = Path(path)
    if not p.is_file():
        raise EndoservoError(f"recording {str(p)!r} does not exist or is not a file")
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:  # a BOM is not part of 't_s'
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader, [])]
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise EndoservoError(f"recording {p.name!r} could not be read as CSV: {exc}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise EndoservoError(
            f"recording {p.name!r} lacks column(s) {missing}; its header is {header}; "
            f"valid: a header containing {', '.join(REQUIRED_COLUMNS)}"
        )
    cols = [header.index(c) for c in REQUIRED_COLUMNS]
    values = np.empty((len(rows), 3))
    lines = np.arange(len(rows)) + 2  # the file's line numbers (the header is line 1)
    blank = np.zeros(len(rows), dtype=bool)
    for r, row in enumerate(rows):
        if not row or all(not cell.strip() for cell in row):
            blank[r] = True
            continue
        for j, c in enumerate(cols):
            try:
                values[r, j] = float(row[c])
            except (IndexError, ValueError):
                cell = row[c] if c < len(row) else "<missing>"
                raise EndoservoError(
                    f"recording {p.name!r}, line {r + 2}, column {REQUIRED_COLUMNS[j]!r}: "
                    f"{cell!r} is not a number"
                ) from None
    values, lines = values[~blank], lines[~blank]
    if not np.all(np.isfinite(values)):
        r, j = np.argwhere(~np.isfinite(values))[0]
        raise EndoservoError(
            f"recording {p.name!r}, line {int(lines[r])}: NaN or infinity in column "
            f"{REQUIRED_COLUMNS[j]!r}; values must be finite"
        )
    t = values[:, 0]
    keep = np.ones(len(t), dtype=bool)  # a header alone (or blank rows) keeps nothing
    keep[1:] = np.diff(t) != 0.0
    values, lines = values[keep], lines[keep]
    t = values[:, 0]
    if np.any(np.diff(t) < 0.0):
        bad = int(lines[np.argmax(np.diff(t) < 0.0) + 1])
        raise EndoservoError(
            f"recording {p.name!r}, line {bad}: t_s decreases; valid: non-decreasing time"
        )
    if len(t) < MIN_SAMPLES:
        raise EndoservoError(
            f"recording {p.name!r} has {len(t)} distinct samples; valid: at least {MIN_SAMPLES}"
        )
    span_s = float(t[-1] - t[0])
    if span_s > MAX_DURATION_S:
        raise EndoservoError(
            f"recording {p.name!r} spans {span_s:g} s (t_s {t[0]:g} to {t[-1]:g}); valid: at "
            f"most {MAX_DURATION_S:g} s (1 h)"
        )
    for j, limit in ((1, MAX_DESIRED_DEG), (2, MAX_MEASURED_DEG)):
        beyond = np.abs(values[:, j]) > limit
        if np.any(beyond):
            r = int(np.argmax(beyond))
            raise EndoservoError(
                f"recording {p.name!r}, line {int(lines[r])}: {REQUIRED_COLUMNS[j]} reaches "
                f"{values[r, j]:g}; valid: -{limit:g} to {limit:g} deg"
            )
    return Recording(name=p.name, t_s=t.copy(), desired_deg=values[:, 1].copy(),
                     measured_deg=values[:, 2].copy())  # fmt: skip


def resample_command(recording: Recording, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """The desired signal, linearly interpolated onto the plant's time grid.

    Returns
    -------
    t_s, desired_deg
        Plant-step times (T,), s, from the recording's first time, and the command (T,),
        deg, at those times.

    Raises
    ------
    EndoservoError
        If the recording spans less than one plant step or more than
        :data:`MAX_DURATION_S`.
    """
    if not recording.duration_s <= MAX_DURATION_S:  # a Recording built in code, not loaded
        raise EndoservoError(
            f"recording {recording.name!r} spans {recording.duration_s:g} s; valid: at most "
            f"{MAX_DURATION_S:g} s (1 h)"
        )
    t0 = recording.t_s[0]
    steps = int(np.floor(recording.duration_s / dt_s + 1e-9))
    if steps < 1:
        raise EndoservoError(
            f"recording {recording.name!r} spans {recording.duration_s:g} s; valid: at least "
            f"one plant step ({dt_s:g} s)"
        )
    t = t0 + dt_s * np.arange(1, steps + 1)
    return t, np.interp(t, recording.t_s, recording.desired_deg)


def sample_at(t_plant_s: FloatArray, values: FloatArray, t_s: FloatArray) -> FloatArray:
    """Values of a plant-rate signal at the recording's sample times (linear interpolation)."""
    return np.interp(t_s, t_plant_s, values)


def desired_period_s(rec: Recording) -> float:
    """The period of a recording's desired signal (s); 0 when it has none.

    From the crossings of the signal's mid-range, interpolated between samples: the
    median interval between upward crossings, or with only one of those, twice the
    median interval between any two (a sine's half period). Exact for a sine even over
    little more than one period, where the FFT's peak lies between coarse bins (on the
    bench recordings, 2 periods of 2π s, it read 6.38-6.45 s). With fewer than two
    crossings, the FFT's peak.
    """
    t, desired = rec.t_s, rec.desired_deg
    d = desired - 0.5 * (desired.max() + desired.min())
    up = (d[:-1] < 0.0) & (d[1:] >= 0.0)
    down = (d[:-1] >= 0.0) & (d[1:] < 0.0)
    crossings = {}
    for name, where in (("up", up), ("any", up | down)):
        i = np.flatnonzero(where)
        crossings[name] = t[i] + (t[i + 1] - t[i]) * (-d[i] / (d[i + 1] - d[i]))
    if crossings["up"].size >= 2:
        return float(np.median(np.diff(crossings["up"])))
    if crossings["any"].size >= 2:
        return 2.0 * float(np.median(np.diff(crossings["any"])))
    spectrum = np.abs(np.fft.rfft(desired - desired.mean()))
    freqs = np.fft.rfftfreq(len(d), d=float(np.median(np.diff(t))))
    f = freqs[1:][np.argmax(spectrum[1:])] if len(freqs) > 1 else 0.0
    return 1.0 / f if f > 0 else 0.0


def evaluated_mask(rec: Recording) -> NDArray[np.bool_]:
    """Recording samples after the first period of its desired signal (as for the sweep);
    every sample when no two would remain."""
    mask = rec.t_s - rec.t_s[0] > desired_period_s(rec)
    return mask if mask.sum() >= 2 else np.ones_like(mask)
