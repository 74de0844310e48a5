# GPU, one call for issue 9 without warp there: the stand-in real and sim datasets were generated
# on the CPU machine (placerec.demo.make_mix_domains(columns=512, frames=160, interval_m=4, seed=0))
# and carried as .prdata/prmix160.tar.xz holding what the trainer reads (dataset.json, frames.jsonl,
# frame.json, lidar/meta.json, lidar/range.npy); carry .prdata and .whlpr1 (faiss-cpu and
# pytorch-metric-learning wheels; timm is on the image). Then the train-step throughput bench.
set -u
t0=$SECONDS
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whlpr1/*.whl || exit 5
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
D=/root/keep/prmix; S=/root/keep/prmix_sweep
mkdir -p $D && tar -C $D -xJf .prdata/prmix160.tar.xz || exit 6
echo "data unpacked at $((SECONDS - t0)) s"
timeout ${SWEEP_S:-420} python3 -m sim.cli placerec sweep-mix --real $D/real_standin --sim $D/sim --sim-share 0,0.25,0.5,0.75 \
  --seeds 3 --config tests/benchmarks/placerec_mix_gpu.yaml --out $S --device cuda --quiet > "$OUT/prmix_sweep.log" 2>&1
tail -12 "$OUT/prmix_sweep.log"
cp $S/results.csv "$OUT/prmix_results.csv"; cp $S/results.png "$OUT/prmix_results.png"
echo "sweep done at $((SECONDS - t0)) s"
left=$((${CALL_S:-540} - (SECONDS - t0)))
[ $left -gt 40 ] && timeout $(( left < 70 ? left : 70 )) python3 tests/benchmarks/bench_placerec.py --device cuda --backbone resnet50 --width 512 > "$OUT/bench_placerec.log" 2>&1 && tail -4 "$OUT/bench_placerec.log"
echo "all done at $((SECONDS - t0)) s"
