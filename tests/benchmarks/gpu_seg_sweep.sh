# GPU: the stand-in real (park, random looks) and sim (town) domains at 513 x 513, the mix-ratio
# sweep (50 real x {0, 50, 150} sim x 3 seeds), and the trainer-vs-plain-loop throughput.
set -u
R=${1:-/root/keep/seg}
t0=$SECONDS
python3 -c "from pathlib import Path; from segmentation.demo import make_domains; make_domains(Path('$R'), size=513, n_real=110, n_sim=200, seed=0, progress=False)" > /root/keep/seg_data.log 2>&1 || { tail -20 /root/keep/seg_data.log; exit 6; }
echo "domains in $((SECONDS - t0)) s"
python3 -m sim.cli sweep-mix --config tests/benchmarks/seg_sweep_gpu.yaml --real "$R/real_standin_park" --sim "$R/sim_town" \
  --real-counts 50 --sim-counts 0,50,150 --seeds 3 --out /root/keep/sweep > "$OUT/sweep.log" 2>&1; tail -20 "$OUT/sweep.log"
cp /root/keep/sweep/results.csv /root/keep/sweep/results.png "$OUT/" 2>/dev/null
echo "sweep done at $((SECONDS - t0)) s"
[ -n "${NO_BENCH:-}" ] || timeout 100 python3 tests/benchmarks/bench_seg.py --device cuda --size 512 --encoder resnet50 --batch 16 --workers 6 > "$OUT/bench_seg.log" 2>&1; tail -4 "$OUT/bench_seg.log"
