"""Why θ2 keeps more than 10° of hysteresis at 270°: the encoder bounds, with and without
the joint's viscous damping (the analysis behind the README's Table II note).

Runs the reference sine (5 periods, the first discarded) closed loop on the ``paper``
plant at 270° with the joint encoder (0.9° counts) as the measurement, so no estimator
error is involved, and prints the hysteresis size per joint for:

* ``none`` (open loop);
* ``encoder-pid-30hz`` with the vision gains (what vision-pid could reach with a perfect
  estimator and no latency);
* ``encoder-pid-1khz`` with its own tuned gains (the best this PID structure reaches);

each on the profile as shipped, on the same profile with the joint damping set to ~0,
and with the servos' rate limit doubled (540 °/s; θ2 barely moves, so the servos' speed
is not what limits it). It then sweeps the limit on |f| of the 1 kHz encoder PID (15°,
25°, 40°), printing for each the best θ2 over a small gain grid (about 40 s): 25° is
better than 15°, but 40° is worse again, so not even this 1 kHz encoder feedback gets
θ2 at 270° below about 10.5°. With ``--oracle`` it then runs
:func:`~endoservo.experiments.bounds.preview_inversion`
(the exact plant, its full state and 100 ms of preview, holding f as the compensators
do; 4 periods of the sine, the first discarded, to keep it short): with |f| <= 15° at
each of the paper's bends, and with |f| <= 25° and 40° at 270°.
That is roughly what a controller with perfect knowledge could reach under each limit
(it is greedy: an indication, not a proof).

The joint damping was identified on the real recordings (``recorded`` profile) and
kept in ``paper``; with the pulled tendon passing e^(−μΦ) ≈ 8 % of its tension through
449° of wrap, that damping makes the joint a slow first-order lag, which no 30 Hz
feedback on the error can undo.

    .venv/bin/python scripts/bounds_at_270.py            # about 1.5 min
    .venv/bin/python scripts/bounds_at_270.py --oracle   # 6-12 min in all on 2 cores
"""

from __future__ import annotations

import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor

from endoservo.control import PIDConfig
from endoservo.experiments.bounds import preview_inversion
from endoservo.experiments.closed_loop import (
    ClosedLoopConfig,
    closed_loop_metrics,
    run_closed_loop,
    sine_evaluation_mask,
)
from endoservo.experiments.trajectories import reference_sine
from endoservo.plant.profiles import load_profile
from endoservo.plant.tsm import TendonSheathPlant

BEND_DEG = 270.0
#: Stands in for "no joint damping" (the config requires a positive value), N·mm·s/rad.
NO_DAMPING_NMMS_PER_RAD = 1e-6
#: How much faster than the profile's servos the third column's are (rate limit).
FAST_SERVO_FACTOR = 2.0
#: The oracle's runs: (bend, limit on |f|), deg.
ORACLE_RUNS = ((0.0, 15.0), (90.0, 15.0), (180.0, 15.0), (270.0, 15.0), (270.0, 25.0),
               (270.0, 40.0))  # fmt: skip
#: Limits on |f| (deg) and the gain grid of the wide-limit sweep of encoder-pid-1khz.
SWEEP_LIMITS_DEG = (15.0, 25.0, 40.0)
SWEEP_KP = (10.0, 20.0, 40.0)
SWEEP_KI_PER_S = (40.0, 100.0)
#: The oracle's preview, ticks (100 ms).
ORACLE_HORIZON_TICKS = 100


def oracle_row(run: tuple[float, float]) -> str:
    """One oracle run on the ``paper`` profile, formatted θ1 / θ2."""
    bend_deg, lead_limit_deg = run
    traj = reference_sine(2, periods=4)
    plant = TendonSheathPlant(load_profile("paper").plant, bend_deg)
    res = preview_inversion(
        plant, traj, horizon_ticks=ORACLE_HORIZON_TICKS, lead_limit_deg=lead_limit_deg
    )
    rows = res.metrics(sine_evaluation_mask(res.t_s, traj))
    label = f"{bend_deg:g}°, |f| <= {lead_limit_deg:g}°"
    return f"{label:<22} " + " / ".join(f"{r['hysteresis_size_deg']:5.2f}" for r in rows)


def main() -> None:
    plant_config = load_profile("paper").plant
    undamped = dataclasses.replace(
        plant_config,
        tendon=dataclasses.replace(
            plant_config.tendon, joint_damping_nmms_per_rad=NO_DAMPING_NMMS_PER_RAD
        ),
    )
    fast_servos = dataclasses.replace(
        plant_config,
        motor=dataclasses.replace(
            plant_config.motor,
            max_speed_deg_s=FAST_SERVO_FACTOR * plant_config.motor.max_speed_deg_s,
        ),
    )
    traj = reference_sine(plant_config.n_joints, periods=5)
    print(f"hysteresis size at {BEND_DEG:g}°, θ1 / θ2 (deg)")
    fast_label = f"servos {FAST_SERVO_FACTOR:g}x faster"
    print(f"{'compensator':<18} {'paper profile':>15} {'no joint damping':>18} {fast_label:>20}")
    for name in ("none", "encoder-pid-30hz", "encoder-pid-1khz"):
        cells = []
        for config in (plant_config, undamped, fast_servos):
            plant = TendonSheathPlant(config, BEND_DEG)
            res = run_closed_loop(plant, traj, ClosedLoopConfig(compensator=name))
            rows = closed_loop_metrics(res, sine_evaluation_mask(res.t_s, traj))
            cells.append(" / ".join(f"{r['hysteresis_size_deg']:5.2f}" for r in rows))
        print(f"{name:<18} {cells[0]:>15} {cells[1]:>18} {cells[2]:>20}")
    print(f"\nencoder-pid-1khz at {BEND_DEG:g}°, paper profile: the best θ2 over Kp in "
          f"{SWEEP_KP}, Ki in {SWEEP_KI_PER_S} /s, per limit on |f|")  # fmt: skip
    for limit in SWEEP_LIMITS_DEG:
        best: tuple[float, float, float, str] | None = None
        for kp in SWEEP_KP:
            for ki in SWEEP_KI_PER_S:
                pid = PIDConfig(kp=(kp, kp), ki=(ki, ki), limit_deg=(limit, limit))
                cfg = ClosedLoopConfig(compensator="encoder-pid-1khz", encoder_pid_1khz=pid)
                res = run_closed_loop(TendonSheathPlant(plant_config, BEND_DEG), traj, cfg)
                rows = closed_loop_metrics(res, sine_evaluation_mask(res.t_s, traj))
                cell = " / ".join(f"{r['hysteresis_size_deg']:5.2f}" for r in rows)
                if best is None or rows[-1]["hysteresis_size_deg"] < best[0]:
                    best = (rows[-1]["hysteresis_size_deg"], kp, ki, cell)
        assert best is not None
        print(f"|f| <= {limit:4.0f}°   θ1 / θ2 {best[3]}   (Kp {best[1]:g}, Ki {best[2]:g} /s)")
    if "--oracle" in sys.argv[1:]:
        print(f"\npreview inversion of the exact plant ({ORACLE_HORIZON_TICKS} ms preview), "
              "paper profile, hysteresis size θ1 / θ2 (deg)")  # fmt: skip
        with ProcessPoolExecutor(max_workers=2) as pool:
            for row in pool.map(oracle_row, ORACLE_RUNS):
                print(row)


if __name__ == "__main__":
    main()
