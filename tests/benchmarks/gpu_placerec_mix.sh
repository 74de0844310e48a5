# GPU: issue 9's place-recognition mix sweep (stand-in real = town seed 1 with a noisy OS1-64,
# sim = town seed 0 with a clean OS1-64, 4 traversals; shares 0, 0.25, 0.5, 0.75 x 3 seeds), then the
# place-recognition train-step throughput against a plain loop.
set -u
D=${1:-/root/keep/prmix}
S=${SWEEP_OUT:-/root/keep/prmix_sweep}
F=${FRAMES:+--frames $FRAMES}  # CPU plumbing checks: FRAMES=20 EPOCHS=1 SEEDS=1 DEVICE=cpu
t0=$SECONDS
python3 -m sim.cli generate-placerec --scene town --scene-seed 1 --seed 11 --traversals train,gallery,q1 \
  --rig scenes/rigs/os1-64-standin-real.yaml --interval ${INTERVAL:-2} --capture-mode distance --out "$D/real_standin" $F --quiet \
  > /root/keep/prmix_data.log 2>&1 || { tail -20 /root/keep/prmix_data.log; exit 6; }
python3 -m sim.cli generate-placerec --scene town --scene-seed 0 --seed 22 --traversals sim_a,sim_b,sim_c,sim_d \
  --rig scenes/rigs/os1-64-clean.yaml --interval ${INTERVAL:-2} --capture-mode distance --out "$D/sim" $F --quiet \
  >> /root/keep/prmix_data.log 2>&1 || { tail -20 /root/keep/prmix_data.log; exit 7; }
tail -2 /root/keep/prmix_data.log; echo "data in $((SECONDS - t0)) s"
timeout $(( ${BUDGET_S:-86400} - (SECONDS - t0) )) python3 -m sim.cli placerec sweep-mix --real "$D/real_standin" --sim "$D/sim" --sim-share 0,0.25,0.5,0.75 --seeds ${SEEDS:-3} \
  --config tests/benchmarks/placerec_mix_gpu.yaml --out "$S" --device ${DEVICE:-cuda} ${EPOCHS:+--epochs $EPOCHS} --quiet \
  > "$OUT/prmix_sweep.log" 2>&1; tail -8 "$OUT/prmix_sweep.log"
cp "$S/results.csv" "$OUT/prmix_results.csv"; cp "$S/results.png" "$OUT/prmix_results.png"; cp /root/keep/prmix_data.log "$OUT/" 2>/dev/null
echo "sweep done at $((SECONDS - t0)) s"
[ -n "${NO_BENCH:-}" ] || timeout 60 python3 tests/benchmarks/bench_placerec.py --device ${DEVICE:-cuda} --backbone resnet50 --width 512 > "$OUT/bench_placerec.log" 2>&1; tail -3 "$OUT/bench_placerec.log"
