"""Rerun the single-trial experiments the README quotes, and print their numbers.

Each case is one ``endoservo experiment`` (default preset's model, ``paper`` profile): the
generalisation cases (135°, 360°, a user image of unseen tissue at 90°), the ``teleop``
master at 90° and 270°, θ2's correction limit at 270° over two seeds, and vision-pid on
the stomach and larynx backgrounds at Table II's four bends (the colon row is Table II's
own trial 0). Every case runs ``none``, ``vision-pid`` and ``vision-pid-ff`` where the
README compares them, and ``vision-observer-pid`` on the generalisation, teleop and
background cases.

Usage (from the repository root, after ``make run`` has built the model)::

    .venv/bin/python scripts/readme_experiments.py            # about 40 min on 2 cores
    .venv/bin/python scripts/readme_experiments.py vision-observer-pid   # only its cases

It prints one row per trial (hysteresis size θ1 / θ2 and RMSE, deg) and writes the JSON
rows to ``runs/readme_experiments/rows.json``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

OUT = Path("runs/readme_experiments")
ENDOSERVO = str(Path(sys.executable).with_name("endoservo"))


def user_tissue(path: Path) -> Path:
    """The README's unseen-tissue image: a mirrored procedural stomach of another seed."""
    import cv2
    import numpy as np

    from endoservo.scene.backgrounds import load_background

    img = np.ascontiguousarray(load_background("stomach", (640, 480), 11)[:, ::-1])
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def trial(name: str, *args: str) -> dict:
    """One ``endoservo experiment``; its ``--json`` rows with the case's name."""
    json_path = OUT / f"{name}.json"
    cmd = [ENDOSERVO, "experiment", *args, "--out", str(OUT / name), "--json", str(json_path)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return {"case": name, "args": args, **json.loads(json_path.read_text())}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    tissue = str(user_tissue(OUT / "user_tissue.jpg"))
    cases: list[tuple[str, list[str]]] = []
    for comp in ("none", "vision-pid", "vision-pid-ff", "vision-observer-pid"):
        cases += [
            (f"{comp}_135", ["--sheath-deg", "135", "--compensator", comp]),
            (f"{comp}_360", ["--sheath-deg", "360", "--compensator", comp]),
            (f"{comp}_user_090",
             ["--sheath-deg", "90", "--compensator", comp, "--background", tissue]),
            (f"{comp}_teleop_090",
             ["--sheath-deg", "90", "--compensator", comp, "--trajectory", "teleop"]),
            (f"{comp}_teleop_270",
             ["--sheath-deg", "270", "--compensator", comp, "--trajectory", "teleop"]),
        ]  # fmt: skip
    for limit in (15, 20, 25):
        config = OUT / f"limit_{limit}.json"
        config.write_text(json.dumps({"pid": {"limit_deg": [15, limit]}}))
        for seed in (0, 1):
            cases.append((f"vision-pid_270_limit{limit}_seed{seed}",
                          ["--sheath-deg", "270", "--compensator", "vision-pid",
                           "--seed", str(seed), "--loop-config", str(config)]))  # fmt: skip
    for comp in ("vision-pid", "vision-observer-pid"):
        for background in ("stomach", "larynx"):
            for bend in (0, 90, 180, 270):
                cases.append((f"{comp}_{background}_{bend:03d}",
                              ["--sheath-deg", str(bend), "--compensator", comp,
                               "--background", background]))  # fmt: skip
    only = sys.argv[1:]
    if only:
        cases = [(n, a) for n, a in cases if any(n.startswith(f"{c}_") for c in only)]
    rows = []
    for name, args in cases:
        row = trial(name, *args)
        rows.append(row)
        j1, j2 = row["joints"]
        est = [j["estimation_rmse_deg"] for j in row["joints"]]
        print(
            f"{name:32s} size {j1['hysteresis_size_deg']:5.1f} / {j2['hysteresis_size_deg']:5.1f}"
            f"  RMSE {j1['rmse_deg']:5.2f} / {j2['rmse_deg']:5.2f}"
            + (f"  est. RMSE {est[0]:.2f} / {est[1]:.2f}" if est[0] is not None else ""),
            flush=True,
        )
    name = "rows.json" if not only else f"rows_{'_'.join(only)}.json"
    (OUT / name).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
