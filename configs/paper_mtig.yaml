# Paper section VI-B stand-in: the Xsens MTi-g MEMS IMU, whose static recordings the paper used and which are
# not public, simulated from the GMWM model of it at 100 Hz that the authors' R package ships (per-sample
# parameters): gyro WN(1.503793e-6) + AR1(0.9968999, 2.428980e-11) + AR1(0.9999001, 1.238142e-12);
# accelerometer WN(5.989778e-5) + AR1(0.9982454, 1.848297e-10) + AR1(0.9999121, 2.435414e-11) +
# AR1(0.9999998, 1.026718e-12), on all three axes. Each of 5 calibration draws is a 2 h synthetic static
# recording (as the paper's "2 h of static data"), fitted with the paper's structures (gyro WN + 2 AR1,
# accelerometer WN + 3 AR1) and both AVLR rules; conventions: paper.
#   torchins run configs/paper_mtig.yaml --out out/paper_mtig
name: paper_mtig
conventions: paper
trajectory:
  data: uav_flight_600s
  smooth: true
gnss:
  rate: 1
  sigma_h: 1.0
  sigma_v: 2.0
  outages: [[300, 360]]
truth:
  gyro: "WN(sigma2=1.503793e-6) + AR1(phi=0.9968999, sigma2=2.428980e-11) + AR1(phi=0.9999001, sigma2=1.238142e-12)"
  accel: "WN(sigma2=5.989778e-5) + AR1(phi=0.9982454, sigma2=1.848297e-10) + AR1(phi=0.9999121, sigma2=2.435414e-11) + AR1(phi=0.9999998, sigma2=1.026718e-12)"
calibration:
  methods:
    - gmwm
    - avlr
    - {method: avlr, name: AVLR-long, rule: long}
    - mle                  # maximum likelihood (Kalman-filter likelihood), the gmwm section's structures
  duration: 7200           # s: 2 h synthetic static recording per draw
  repeats: 5
  gmwm: {gyro: "WN + 2*AR1", accel: "WN + 3*AR1"}
  avlr: {gyro: auto, accel: auto}
  max_tau_c: recording     # the third accelerometer AR1 (tau_c 5e4 s) is far beyond a 2 h recording
filters:
  true model: truth
n_runs: 500
seed: 2023
output_rate: 1
outputs:
  compare: [[AVLR, GMWM], [AVLR-long, GMWM], [MLE, GMWM], [true model, GMWM]]
  level: 0.7
