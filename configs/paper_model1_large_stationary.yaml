# Paper section VI-A1, large model set, with a stationary truth: every Gauss-Markov truth state starts in its
# stationary law (a turn-on bias of sd 2.2e-4 rad/s at the largest AR1 variance), the filters start with a random
# initial error that their P0 describes and with their sensor states' stationary variances (conventions:
# realistic). Otherwise as paper_model1_large.yaml, plus AVLR-bias: AVLR with a random-constant (turn-on bias)
# term sized from the calibration recording, the state an AVLR white noise + random walk model lacks.
# This departs from the paper on purpose: it asks what the paper's comparison becomes for a sensor that is
# switched on with a bias, which the paper's software does not simulate.
#   torchins run configs/paper_model1_large_stationary.yaml --out out/paper_model1_large_stationary
name: paper_model1_large_stationary
conventions: realistic     # stationary truth start, random initial error, stationary sensor P0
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
    - {method: avlr, name: AVLR-bias, turn_on_bias: true}   # + RC(recording variance - white noise)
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
  compare: [[AVLR, GMWM], [AVLR-long, GMWM], [MLE, GMWM], [AVLR-bias, GMWM]]
  level: 0.7
