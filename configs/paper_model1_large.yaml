# Paper section VI-A1, "large" model set: gyro noise = white noise + one Gauss-Markov process (AR1) whose
# stationary variance (5e-8 rad^2/s^2) is large against the white noise; 12 instances with the correlation
# time tau_c spanning 10 ms to 10^4 s. Each instance: a 3 h synthetic static recording sampled from the true
# model, GMWM and AVLR fits, then 500 Monte-Carlo runs of the real 600 s UAV flight with a 60 s GNSS outage,
# all fitted models on the same noise realisations. Run as the authors' software ran it (conventions: paper:
# truth Gauss-Markov states start at zero, the filter starts at the true state with P0 = 0), with 5 independent
# calibration recordings per instance and both automatic AVLR rules; paper_model1_large_stationary.yaml is the
# same study with a stationary (turn-on bias) truth.
#   torchins run configs/paper_model1_large.yaml --out out/paper_model1_large
#   reduced size:  ... --runs 50 --instances 4 --set calibration.repeats=1
name: paper_model1_large
conventions: paper         # authors' software: zero-start truth, P0 = 0 (torchins.conventions)
trajectory:
  data: uav_flight_600s    # real fixed-wing UAV flight, 100 Hz (data folder trajectories/)
  smooth: true             # jittery positions: smoothed before the noise-free IMU readings are derived
gnss:
  rate: 1                  # Hz, position fixes
  sigma_h: 1.0             # m
  sigma_v: 2.0             # m
  outages: [[300, 360]]    # s: one 60 s outage in the middle of the flight
instances:
  parameters:
    tau_c: {logspace: [-2, 4], count: 12}   # s, correlation time of the AR1 (10 ms .. 10^4 s)
  unit: s
truth:                     # per sample at 100 Hz
  gyro: "WN(sigma2=1e-12) + GM(tau_c={tau_c}, variance=5e-8)"   # WN sigma = 1e-6 rad/s
  accel: "WN(sigma2=2.5e-9)"                                    # WN sigma = 5e-5 m/s^2
calibration:
  methods:
    - gmwm
    - avlr                 # white noise from the shortest -1/2 region (tangent at the first level if none)
    - {method: avlr, name: AVLR-long, rule: long}   # white noise from the longest -1/2 region
    - mle                  # maximum likelihood (Kalman-filter likelihood), the gmwm section's structures
  duration: 10800          # s: 3 h synthetic static recording per instance
  repeats: 5               # independent recordings (draws) per instance; every method fits each
  gmwm: {gyro: "WN + AR1", accel: "WN"}
  avlr: {gyro: auto, accel: auto}   # automatic white noise + random walk regions of the Allan deviation
  # A recording of T s cannot tell a Gauss-Markov process with tau_c >> T from a random walk: unbounded,
  # GMWM may return phi -> 1 with an innovation variance that implies an absurd stationary variance (the
  # filter's initial uncertainty of that state). Bound fitted correlation times at the recording's length.
  max_tau_c: recording
n_runs: 500
seed: 2023
output_rate: 1             # Hz
outputs:
  compare: [[AVLR, GMWM], [AVLR-long, GMWM], [MLE, GMWM]]
  level: 0.7
