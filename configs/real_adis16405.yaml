# Paper section VI-B with a real sensor, an Analog Devices ADIS16405 MEMS IMU: the models are calibrated on
# one static recording (adis16405_imu1, 10^4 s) and the flight's IMU readings are corrupted with windows of
# the five other recordings of the same sensor (imu2..imu6), one recording and start drawn per run. Five
# calibration draws: consecutive 2000 s windows of adis16405_imu1, each fitted by every method; conventions:
# paper (the filter starts at the true state with P0 = 0, as the authors' software).
#   torchins run configs/real_adis16405.yaml --out out/real_adis16405
name: real_adis16405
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
  static: [adis16405_imu2, adis16405_imu3, adis16405_imu4, adis16405_imu5, adis16405_imu6]
  remove_mean: true        # per recording: gravity on the accelerometer, turn-on biases
calibration:
  methods:
    - gmwm
    - avlr
    - {method: avlr, name: AVLR-long, rule: long}
    - mle                  # maximum likelihood (Kalman-filter likelihood), the gmwm section's structures
  static: adis16405_imu1   # real calibration recording (data folder static/)
  repeats: 5               # draws: consecutive windows of duration s
  duration: 2000
  gmwm: {gyro: "WN + 2*AR1", accel: "WN + 3*AR1"}   # the paper's structures for its MEMS IMU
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
