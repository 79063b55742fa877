"""Derive the built-in ``paper`` profile (how its numbers were obtained; not run by users).

The paper's instrument is not the bench of the recordings, so the ``paper`` profile keeps
the ``recorded`` profile's damping and geometry and re-identifies the friction, routing
bend, tendon stiffness and backbone stiffness so that the open-loop hysteresis size on
the reference sine (both joints, 7 periods at 0.2 Hz) rises from about 17° at 0° to about
29° at 270°: the span of the paper's Table II (17–30°, mean 22.75°), made monotonic in the
bend as the physics requires.

    .venv/bin/python scripts/derive_paper_profile.py
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import least_squares

from endoservo.experiments.plant_sweep import sweep
from endoservo.plant.profiles import Profile, load_profile, save_profile

BENDS_DEG = (0.0, 90.0, 180.0, 270.0)
TARGET_DEG = {0.0: 17.0, 90.0: 21.0, 180.0: 25.0, 270.0: 29.0}
FITTED = ("friction_coefficient", "routing_bend_deg", "tendon_ea_n",
          "backbone_stiffness_nmm_per_rad")  # fmt: skip
OUT = "src/endoservo/plant/profile_data/paper.json"


def main() -> None:
    base = load_profile("recorded").plant
    x0 = np.log([getattr(base.tendon, f) for f in FITTED])
    x0[2] += np.log(4.0)  # a stiffer transmission than the bench's: smaller loops

    def config(x):
        values = dict(zip(FITTED, np.exp(x), strict=True))
        return dataclasses.replace(base, tendon=dataclasses.replace(base.tendon, **values))

    def residual(x):
        rows = sweep(config(x), BENDS_DEG)
        return np.array([r["hysteresis_size_deg"] - TARGET_DEG[r["bend_deg"]] for r in rows])

    sol = least_squares(residual, x0, diff_step=1e-3, max_nfev=60)
    cfg = config(sol.x)
    rows = sweep(cfg, BENDS_DEG)
    for r in rows:
        print(
            f"bend {r['bend_deg']:5.0f}  joint {r['joint']}  size {r['hysteresis_size_deg']:6.2f}"
        )
    save_profile(OUT, Profile(
        name="paper",
        description=(
            "Open-loop hysteresis on the reference sine about as large as the paper's "
            "Table II (17-30 deg), rising with the bend; derived from 'recorded' by "
            "scripts/derive_paper_profile.py"
        ),
        plant=cfg,
        fit={"targets_deg": {str(k): v for k, v in TARGET_DEG.items()},
             "sizes_deg": [r["hysteresis_size_deg"] for r in rows]},
    ))  # fmt: skip
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
