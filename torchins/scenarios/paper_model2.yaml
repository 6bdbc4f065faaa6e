# Paper section VI-A2: gyro noise = white noise + two Gauss-Markov processes (AR1) of equal variance with
# correlation times a decade apart, which gives the flat "bias instability" region of the wavelet variance
# typical of MEMS gyros; 12 instances with the first correlation time tau_c1 spanning 0.1 s to 316 s
# (tau_c2 = 10 tau_c1). The paper does not list its parameters; these reproduce the shapes of its Fig. 9.
# Same pipeline as paper_model1_large.yaml (3 h calibration recording, GMWM "WN + 2*AR1" vs AVLR).
#   torchins run configs/paper_model2.yaml --out out/paper_model2
name: paper_model2
trajectory:
  data: uav_flight_600s
  smooth: true
gnss:
  rate: 1
  sigma_h: 1.0
  sigma_v: 2.0
  outages: [[300, 360]]
instances:
  parameters:
    tau_c1: {logspace: [-1, 2.5], count: 12}   # s
    tau_c2: {logspace: [0, 3.5], count: 12}    # s, = 10 tau_c1
  axis: tau_c1
  unit: s
truth:                     # per sample at 100 Hz
  gyro: "WN(sigma2=1e-8) + GM(tau_c={tau_c1}, variance=5e-9) + GM(tau_c={tau_c2}, variance=5e-9)"
  accel: "WN(sigma2=2.5e-9)"
calibration:
  methods: [gmwm, avlr]
  duration: 10800
  gmwm: {gyro: "WN + 2*AR1", accel: "WN"}
  avlr: {gyro: auto, accel: auto}
  # A recording of T s cannot tell a Gauss-Markov process with tau_c >> T from a random walk: unbounded,
  # GMWM may return phi -> 1 with an innovation variance that implies an absurd stationary variance (the
  # filter's initial uncertainty of that state). Bound fitted correlation times at the recording's length.
  max_tau_c: recording
initial: {position: 1.0, velocity: 0.1, attitude: 0.01}
n_runs: 500
seed: 2023
output_rate: 1
outputs:
  compare: [AVLR, GMWM]
  level: 0.7
