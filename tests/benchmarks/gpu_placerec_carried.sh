# GPU, second of two calls for issue 9 (no MuJoCo needed there). The first call, carrying .whl3 and
# .wp1, ran: mkdir -p /root/keep/whl && cp .whl3/*.whl /root/keep/whl/ && cp .wp1/part.aa /root/keep/
# This one carries .wp2 and .whlpr (trimesh, mapbox-earcut, shapely, typing-extensions), rebuilds
# warp + wheels under /tmp/site and runs gpu_placerec_mix.sh, then the throughput bench if time is left.
set -u
t0=$SECONDS
mkdir -p /root/keep/whl && cp .whlpr/*.whl /root/keep/whl/
source tests/benchmarks/gpu_env.sh || exit 3
python3 -c "import warp as wp; wp.config.log_level = wp.LOG_WARNING; wp.init(); print('warp', wp.__version__, wp.get_cuda_device_count(), 'cuda devices')"
BUDGET_S=$((${CALL_S:-450} - (SECONDS - t0))) NO_BENCH=1 INTERVAL=${INTERVAL:-4} bash tests/benchmarks/gpu_placerec_mix.sh
left=$((${CALL_S:-450} + 100 - (SECONDS - t0)))
[ $left -gt 40 ] && timeout $(( left < 60 ? left : 60 )) python3 tests/benchmarks/bench_placerec.py --device cuda --backbone resnet50 --width 512 > "$OUT/bench_placerec.log" 2>&1; tail -3 "$OUT/bench_placerec.log" 2>/dev/null
echo "all done at $((SECONDS - t0)) s"
