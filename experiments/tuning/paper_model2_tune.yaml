# Tune a WN + 2*AR1 gyro filter model from its AVLR fit through the EKF (experimental), for the Model 2 instance
# of experiments/tuning_model2.py (torchins/scenarios/paper_model2.yaml with tau_c1 = 8.11 s):
#   torchins tune experiments/tuning/paper_model2_tune.yaml --out out/tune_model2
# A scenario file (trajectory, gnss, truth, calibration, initial) plus the `tuning` section
# (see torchins/tuning/command.py for every key).
name: paper_model2_tune
trajectory: {data: uav_flight_600s, smooth: true, start: 240, duration: 120}
gnss: {rate: 1, sigma_h: 1.0, sigma_v: 2.0, outages: [[300, 360]]}
truth:                     # per sample at 100 Hz
  gyro: "WN(sigma2=1e-8) + GM(tau_c=8.11, variance=5e-9) + GM(tau_c=81.1, variance=5e-9)"
  accel: "WN(sigma2=2.5e-9)"
calibration:
  methods: [avlr, gmwm]
  duration: 10800          # s of synthetic static recording
  gmwm: {gyro: "WN + 2*AR1", accel: "WN"}
  avlr: {gyro: auto, accel: auto}
initial: {position: 1.0, velocity: 0.1, attitude: 0.01}
tuning:
  init: avlr
  structure: {gyro: "WN + 2*AR1", accel: "WN"}
  learn: ["gyro.*.AR1[*"]     # the AR1s; the white noise stays at AVLR's value
  tie_axes: true
  losses: [nll]
  train: {runs: 64, seed: 1001}          # fresh replicates every iteration
  validation: {runs: 32, seed: 2002}
  start: 270               # s: 240..270 s is burn-in without gradient
  checkpoint: 200          # samples per checkpointed segment
  iterations: 16
  lr: 0.5
  lr_decay: 0.92
  patience: 6
