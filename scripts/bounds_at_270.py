"""Why θ2 keeps more than 10° of hysteresis at 270°: the encoder bounds, with and without
the joint's viscous damping (the analysis behind the README's Table II note).

Runs the reference sine (5 periods, the first discarded) closed loop on the ``paper``
plant at 270° with the exact joint encoder as the measurement, so no estimator error is
involved, and prints the hysteresis size per joint for:

* ``none`` (open loop);
* ``encoder-pid-30hz`` with the vision gains (what vision-pid could reach with a perfect
  estimator and no latency);
* ``encoder-pid-1khz`` with its own tuned gains (the best this PID structure reaches);

each on the profile as shipped and on the same profile with the joint damping set to
~0. The joint damping was identified on the real recordings (``recorded`` profile) and
kept in ``paper``; with the pulled tendon passing e^(−μΦ) ≈ 8 % of its tension through
449° of wrap, that damping makes the joint a slow first-order lag, which no 30 Hz
feedback on the error can undo.

    .venv/bin/python scripts/bounds_at_270.py            # about 30 s
"""

from __future__ import annotations

import dataclasses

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


def main() -> None:
    plant_config = load_profile("paper").plant
    undamped = dataclasses.replace(
        plant_config,
        tendon=dataclasses.replace(
            plant_config.tendon, joint_damping_nmms_per_rad=NO_DAMPING_NMMS_PER_RAD
        ),
    )
    traj = reference_sine(plant_config.n_joints, periods=5)
    print(f"hysteresis size at {BEND_DEG:g}°, θ1 / θ2 (deg)")
    print(f"{'compensator':<18} {'paper profile':>15} {'no joint damping':>18}")
    for name in ("none", "encoder-pid-30hz", "encoder-pid-1khz"):
        cells = []
        for config in (plant_config, undamped):
            plant = TendonSheathPlant(config, BEND_DEG)
            res = run_closed_loop(plant, traj, ClosedLoopConfig(compensator=name))
            rows = closed_loop_metrics(res, sine_evaluation_mask(res.t_s, traj))
            cells.append(" / ".join(f"{r['hysteresis_size_deg']:5.2f}" for r in rows))
        print(f"{name:<18} {cells[0]:>15} {cells[1]:>18}")


if __name__ == "__main__":
    main()
