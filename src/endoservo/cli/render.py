"""``endoservo render``: render one CAD silhouette or one simulated endoscope frame."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from endoservo.errors import EndoservoError, check_choice, check_finite, check_int
from endoservo.io import check_image_suffix, write_image_atomic

from ._common import background_inputs, check_output_file, console, refuse_overwriting_inputs

CAMERAS = ("cad", "endoscope")
DEFAULT_CAD_SIZE = "100x100"


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"WxH"`` (e.g. ``"100x100"``) into ``(width, height)``."""
    parts = text.lower().replace(" ", "").split("x")
    # ASCII decimals only: '²' passes isdigit() and int() then refuses it
    if len(parts) != 2 or not all(p.isascii() and p.isdecimal() for p in parts):
        raise EndoservoError(f"--size={text!r} is not WxH; valid: e.g. 100x100 or 640x480")
    w, h = int(parts[0]), int(parts[1])
    if not (4 <= w <= 2048 and 4 <= h <= 2048):
        raise EndoservoError(f"--size={text!r} is out of range; valid: 4 to 2048 per side")
    return w, h


def _check_out(path: Path, option: str) -> None:
    check_output_file(path, option)
    check_image_suffix(path, option)


def render(
    theta1: Annotated[
        float, typer.Option("--theta1", help="Pitch angle theta1, degrees, in [-90, 90].")
    ],
    theta2: Annotated[
        float,
        typer.Option("--theta2", help="Yaw angle theta2 (after pitch), degrees, in [-90, 90]."),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output image (.png, .jpg, ...).")],
    camera: Annotated[
        str, typer.Option("--camera", help="cad (clean silhouette) or endoscope (RGB frame).")
    ] = "endoscope",
    background: Annotated[
        str,
        typer.Option("--background", help="colon, stomach, larynx, or an image file (endoscope)."),
    ] = "colon",
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the mismatch and noise (endoscope).")
    ] = 0,
    size: Annotated[
        str | None, typer.Option("--size", help="WxH of the CAD silhouette (default 100x100).")
    ] = None,
    mask_out: Annotated[
        Path | None,
        typer.Option("--mask-out", help="Also write the endoscope's ground-truth mask (PNG)."),
    ] = None,
    theta1_vel: Annotated[
        float, typer.Option("--theta1-vel", help="Pitch velocity, deg/s (motion blur).")
    ] = 0.0,
    theta2_vel: Annotated[
        float, typer.Option("--theta2-vel", help="Yaw velocity, deg/s (motion blur).")
    ] = 0.0,
    frame_index: Annotated[
        int, typer.Option("--frame-index", help="Frame number (noise and drift).")
    ] = 0,
    clean: Annotated[
        bool,
        typer.Option("--clean", help="Endoscope without mismatch and without corruptions."),
    ] = False,
) -> None:
    """Render one CAD silhouette or one endoscope frame at (theta1, theta2).

    Angles are in degrees; +theta1 moves the tip up in the image, +theta2 to the right.
    The CAD silhouette shows the full 640x480 field of view resized to --size.
    """
    from endoservo.scene import CadRenderer, EndoscopeRenderer, SceneConfig, check_angles

    check_choice("--camera", camera, CAMERAS)
    check_angles(theta1, theta2, names=("--theta1", "--theta2"))
    check_finite("--theta1-vel", theta1_vel)
    check_finite("--theta2-vel", theta2_vel)
    check_int("--frame-index", frame_index, 0)
    _check_out(out, "--out")
    if mask_out is not None:
        _check_out(mask_out, "--mask-out")
    inputs = background_inputs([background]) if camera == "endoscope" else []
    refuse_overwriting_inputs(inputs, [("--out", out), ("--mask-out", mask_out)])
    if camera == "cad":
        if mask_out is not None:
            raise EndoservoError("--mask-out applies to --camera endoscope only")
        wh = parse_size(size or DEFAULT_CAD_SIZE)
        cad = CadRenderer(SceneConfig())
        try:
            silhouette = cad.render(theta1, theta2, size=wh)
        finally:
            cad.close()
        write_image_atomic(out, silhouette.astype("uint8") * 255)
        console.print(
            f"wrote {out} (CAD silhouette {wh[0]}x{wh[1]}, theta=({theta1:g}, {theta2:g}) deg)"
        )
        return
    if size is not None:
        raise EndoservoError(
            f"--size={size!r} applies to --camera cad only; the endoscope renders at its "
            "calibrated 640x480"
        )
    config = SceneConfig.clean() if clean else SceneConfig()
    endo = EndoscopeRenderer(config, background=background, seed=seed)
    try:
        frame = endo.render(theta1, theta2, theta1_vel, theta2_vel, frame_index=frame_index)
    finally:
        endo.close()
    write_image_atomic(out, frame.image)
    h, w = frame.image.shape[:2]
    console.print(
        f"wrote {out} (endoscope {w}x{h}, background {background!r}, seed {seed}, "
        f"theta=({theta1:g}, {theta2:g}) deg)"
    )
    if mask_out is not None:
        write_image_atomic(mask_out, frame.mask.astype("uint8") * 255)
        console.print(f"wrote {mask_out} (ground-truth mask)")
