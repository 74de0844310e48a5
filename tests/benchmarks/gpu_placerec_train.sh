# GPU stage 2: train + evaluate on the traversals, with the random-init baseline; throughput.
set -u
D=${1:-/root/keep/town_pr}
python3 tests/benchmarks/placerec_town.py --data "$D" --config tests/benchmarks/placerec_town_gpu.yaml \
  --out /root/keep/placerec_run --device cuda > "$OUT/placerec.log" 2>&1; tail -25 "$OUT/placerec.log"
cp /root/keep/placerec_run/run/log.csv "$OUT/placerec_log.csv" 2>/dev/null
timeout 120 python3 tests/benchmarks/bench_placerec.py --device cuda > "$OUT/bench_placerec.log" 2>&1; tail -12 "$OUT/bench_placerec.log"
