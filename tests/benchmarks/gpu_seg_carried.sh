# GPU, one call, no warp or MuJoCo there: issue 5's 513 x 513 sweep on data generated on the CPU
# machine and carried in .segdata (make_domains(size=513, n_real=100, n_sim=180, seed=0): 50 real +
# 10 val + 40 test, 150 sim + 30 val), then the trainer-vs-plain-loop throughput. Carry .segdata,
# .whlseg (segmentation-models-pytorch + timm wheels).
set -u
t0=$SECONDS
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whlseg/*.whl || exit 5
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
python3 -c "import torch, timm, segmentation_models_pytorch as smp; print('torch', torch.__version__, 'timm', timm.__version__, 'smp', smp.__version__)"
mkdir -p /root/keep
timeout ${SWEEP_S:-300} python3 -m sim.cli sweep-mix --config tests/benchmarks/seg_sweep_gpu.yaml --real .segdata/real_standin_park --sim .segdata/sim_town \
  --real-counts 50 --sim-counts ${SIM_COUNTS:-0,50,150} --seeds 3 ${STEPS:+--steps $STEPS} --out /root/keep/sweep > "$OUT/sweep.log" 2>&1; tail -25 "$OUT/sweep.log"
cp /root/keep/sweep/results.csv /root/keep/sweep/results.png "$OUT/" 2>/dev/null
echo "sweep done at $((SECONDS - t0)) s"
timeout ${BENCH_S:-75} python3 tests/benchmarks/bench_seg.py --device cuda --size 512 --encoder resnet50 --batch 16 --workers 6 > "$OUT/bench_seg.log" 2>&1; tail -8 "$OUT/bench_seg.log"
echo "all done at $((SECONDS - t0)) s"
