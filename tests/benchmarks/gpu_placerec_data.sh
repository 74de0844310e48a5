# GPU stage 1: the town place-recognition traversals (LiDAR only) + the generation benchmark.
set -u
D=${1:-/root/keep/town_pr}
t0=$SECONDS; python3 -m sim.cli generate-placerec --scene town \
  --traversals scenes/rigs/town_placerec_traversals.yaml --rig scenes/rigs/os1-128-only.yaml \
  --out "$D" --quiet > "$OUT/gen_placerec.log" 2>&1; tail -3 "$OUT/gen_placerec.log"
echo "generate-placerec took $((SECONDS - t0)) s"; du -sh "$D"
timeout 200 python3 tests/benchmarks/bench_generate.py --frames 64 > "$OUT/generate.log" 2>&1; tail -22 "$OUT/generate.log"
