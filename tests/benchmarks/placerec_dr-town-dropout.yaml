# dr-town with more LiDAR dropout, for the issue-15 place-recognition sweep (RESULTS.md, "Rerun with
# today's code (precise BN)"). Why this range: the stand-in real TRAINING traversal has 56 % no-return
# pixels, the clean sim 35 %, dr-town's lidar_noise (dropout <= 0.08) 37 %; base dropout 0.1-0.35
# brings the sim to 50 %. Chosen against dr-town on the validation queries v1+v2 only (sim-only,
# recall@1 at 5 m: 0.890 vs 0.822, 5 seeds). Written last session as /tmp/placerec/scen/dr-town-dropout.yaml.
extends: dr-town-v1
name: dr-town-dropout
randomizers:
  lidar_noise:
    params:
      dropout: {uniform: [0.1, 0.35]}
