#!/usr/bin/env bash
# Regenerate the README's render images: for each built-in background, a CAD silhouette
# and an endoscope frame of the same pose (theta1 = 20 deg, theta2 = -10 deg), seed 0.
# Usage: docs/make_render_images.sh   (from anywhere; uses .venv/bin/endoservo if present)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${ENDOSERVO:-$root/.venv/bin/endoservo}"
[ -x "$bin" ] || bin="endoservo"
out="$root/docs/images"
mkdir -p "$out"
for bg in colon stomach larynx; do
  "$bin" render --theta1 20 --theta2 -10 --camera cad --size 640x480 \
    --out "$out/render_${bg}_cad.png"
  "$bin" render --theta1 20 --theta2 -10 --camera endoscope --background "$bg" --seed 0 \
    --out "$out/render_${bg}_endoscope.png"
done
