#!/usr/bin/env bash
# Re-measure the README's experiment figures with the shipped sets: the delay study
# (Table II, CV/FIFO/MVP) and the density scans of 2D RANDOM, STAR and EDGE (Fig. 5),
# each algorithm's set evolved for that scenario. Pause background evolutions first.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/measure-$(date -u +%Y%m%d-%H%M)}
mkdir -p "$out"
echo "delay study -> $out/delay-study"
python -m uavtraffic delay-study --seeds 10 --workers 2 --out "$out/delay-study" | tee "$out/delay-study.txt"
for sc in random star edge; do
  echo "scan $sc -> $out/scan-$sc"
  python -m uavtraffic scan --params "cv-2d-$sc,fifo-2d-$sc,mvp-2d-$sc" --scenario "$sc" \
    --mfp 10:100:15 --seeds 3 --workers 2 --out "$out/scan-$sc" | tee "$out/scan-$sc.txt"
  cp "$out/scan-$sc/scan.png" "docs/scan-2d-$sc.png"
done
