# GPU, one call when device time is short: issue 5's segmentation sweep, issue 9's place-
# recognition mix sweep (frames every 4 m), then both throughput benchmarks while time is left.
set -u
T0=$SECONDS
NO_BENCH=1 bash tests/benchmarks/gpu_seg_sweep.sh
echo "== seg sweep done at $((SECONDS - T0)) s"
if [ $((SECONDS - T0)) -lt ${PR_START_BY:-330} ]; then
  NO_BENCH=1 INTERVAL=${INTERVAL:-4} bash tests/benchmarks/gpu_placerec_mix.sh
else
  echo "== no time left for the placerec sweep"
fi
echo "== placerec sweep done at $((SECONDS - T0)) s"
if [ $((SECONDS - T0)) -lt 470 ]; then
  timeout 60 python3 tests/benchmarks/bench_seg.py --device cuda --size 512 --encoder resnet50 --batch 16 --workers 6 > "$OUT/bench_seg.log" 2>&1; tail -4 "$OUT/bench_seg.log"
fi
if [ $((SECONDS - T0)) -lt 540 ]; then
  timeout 45 python3 tests/benchmarks/bench_placerec.py --device cuda --backbone resnet50 --width 512 > "$OUT/bench_placerec.log" 2>&1; tail -3 "$OUT/bench_placerec.log"
fi
echo "== all done at $((SECONDS - T0)) s"
