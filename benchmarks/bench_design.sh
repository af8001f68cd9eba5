#!/usr/bin/env bash
# Protocol design on the default grid for both series-strain laws (issue 14 §4), and under
# a 5 µm sphere (issue 21 §1, MODEL.md §10), timed.
#   PYTHONPATH=. bash benchmarks/bench_design.sh [OUT_DIR] [RUNS...]
# RUNS: any of printed consistent sphere-printed sphere-consistent (default: all four).
# (the old grid: ≈ 10 min each on 2 cores; with admissibility only ≈ 10 of its 40 protocols
#  are scored, MODEL.md §11; the sphere's grid replaces z₀ = 0 by 200 nm, studies/design.py,
#  and its 13 admissible protocols take ≈ 2 min: the draws and cells the steady route
#  refuses are left out and counted, not sent to the reference route; docs/design.md)
# Writes OUT_DIR/<run>/design.{csv,md,png} and the wall times.
set -euo pipefail
out="${1:-design-bench}"
shift || true
runs=("$@")
[ ${#runs[@]} -eq 0 ] && runs=(printed consistent sphere-printed sphere-consistent)
here="$(cd "$(dirname "$0")" && pwd)"
mkdir -p "$out"
cat > "$out/consistent.toml" <<'TOML'
base = "cervical"
name = "cervical-consistent"
description = "The cervical scene with the self-consistent Eq. 5 -> 6 series strain (MODEL.md §3)."
[cell]
series_strain = "consistent"
TOML
cat > "$out/sphere-consistent.toml" <<TOML
base = "$here/scenes/cervical_sphere.toml"
name = "cervical-sphere-consistent"
description = "The cervical sphere scene with the self-consistent Eq. 5 -> 6 series strain (MODEL.md §3)."
[cell]
series_strain = "consistent"
TOML
for law in "${runs[@]}"; do
  case "$law" in
    printed) scene=cervical ;;
    consistent) scene="$out/consistent.toml" ;;
    sphere-printed) scene="$here/scenes/cervical_sphere.toml" ;;
    sphere-consistent) scene="$out/sphere-consistent.toml" ;;
    *) echo "unknown run $law" >&2; exit 2 ;;
  esac
  start=$(date +%s)
  python -m brushmap design --scene "$scene" --out "$out/$law" --quiet
  echo "$law: $(( $(date +%s) - start )) s" | tee -a "$out/times.txt"
done
