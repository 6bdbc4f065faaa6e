# Paper section VI-A2: gyro noise = white noise + two Gauss-Markov processes (AR1) with correlation times a
# factor 31 apart, which gives the flat "bias instability" region of the wavelet variance typical of MEMS
# gyros (Fig. 9). The white noise and both AR1 variances are those of the GMWM model of the Xsens MTi-g gyro
# at 100 Hz that the authors' R package ships (WN 1.503793e-6; AR1 phi 0.9968999, sigma2 2.428980e-11, i.e.
# tau_c 3.22 s, variance 3.92e-9; AR1 phi 0.9999001, sigma2 1.238142e-12, i.e. tau_c 100.1 s, variance
# 6.20e-9); 12 instances sweep tau_c1 over 3.5 decades (0.083 s .. 261 s, tau_c2 = 31.08 tau_c1, as the paper's
# 0.1 .. 316 s), and instance 5 is that MTi-g gyro model exactly (the paper's Fig. 9b).
# Run as the authors' software ran it (conventions: paper), 5 calibration draws, both AVLR rules.
#   torchins run configs/paper_model2.yaml --out out/paper_model2
#   reduced size:  ... --runs 50 --instances 4 --set calibration.repeats=1
name: paper_model2
conventions: paper         # authors' software: zero-start truth, P0 = 0 (torchins.conventions)
trajectory:
  data: uav_flight_600s
  smooth: true
gnss:
  rate: 1
  sigma_h: 1.0
  sigma_v: 2.0
  outages: [[300, 360]]
instances:
  parameters:              # s; tau_c2 = 31.0787 tau_c1 (the MTi-g ratio); instance 5: 3.2207 s and 100.095 s
    tau_c1: [0.08261162342, 0.171879062, 0.3576059968, 0.7440234284, 1.547990993, 3.220699809, 6.700883474,
             13.94164063, 29.00652493, 60.35003416, 125.562322, 261.2408912]
    tau_c2: [2.567460241, 5.341774433, 11.11392248, 23.12326634, 48.10951732, 100.0951, 208.2546158,
             433.2877934, 901.4845176, 1875.599424, 3902.311275, 8119.022163]
  axis: tau_c1
  unit: s
truth:                     # per sample at 100 Hz
  gyro: "WN(sigma2=1.503793e-6) + GM(tau_c={tau_c1}, variance=3.923665181e-9) + GM(tau_c={tau_c2}, variance=6.197216458e-9)"
  accel: "WN(sigma2=2.5e-9)"
calibration:
  methods:
    - gmwm
    - avlr                 # white noise from the shortest -1/2 region (tangent at the first level if none)
    - {method: avlr, name: AVLR-long, rule: long}   # white noise from the longest -1/2 region
    - mle                  # maximum likelihood (Kalman-filter likelihood), the gmwm section's structures
  duration: 10800
  repeats: 5               # independent recordings (draws) per instance; every method fits each
  gmwm: {gyro: "WN + 2*AR1", accel: "WN"}
  avlr: {gyro: auto, accel: auto}
  # A recording of T s cannot tell a Gauss-Markov process with tau_c >> T from a random walk: unbounded,
  # GMWM may return phi -> 1 with an innovation variance that implies an absurd stationary variance (the
  # filter's initial uncertainty of that state). Bound fitted correlation times at the recording's length.
  max_tau_c: recording
n_runs: 500
seed: 2023
output_rate: 1
outputs:
  compare: [[AVLR, GMWM], [AVLR-long, GMWM], [MLE, GMWM]]
  level: 0.7
