# A car instead of a UAV: the real ADIS16405 noise of real_adis16405.yaml on the built-in 10-minute urban drive
# (stops at lights, 90-degree turns, a graded road) with a 60 s GNSS outage (a tunnel). Models calibrated on one
# static recording (adis16405_imu1), the drive's IMU readings corrupted with windows of the five others.
#   torchins run configs/car_adis16405.yaml --out out/car_adis16405
name: car_adis16405
trajectory:
  generator: car_drive
  duration: 600            # s
  freq: 100                # Hz, the recordings' rate
gnss:
  rate: 1
  sigma_h: 1.5             # m, a car's receiver among buildings
  sigma_v: 3.0
  outages: [[300, 360]]
truth:
  static: [adis16405_imu2, adis16405_imu3, adis16405_imu4, adis16405_imu5, adis16405_imu6]
  remove_mean: true
calibration:
  methods: [gmwm, avlr]
  static: adis16405_imu1
  gmwm: {gyro: "WN + 2*AR1", accel: "WN + 3*AR1"}
  avlr: {gyro: auto, accel: auto}
  max_tau_c: recording     # see real_adis16405.yaml
initial: {position: 1.5, velocity: 0.1, attitude: 0.01}
n_runs: 500
seed: 2024
output_rate: 1
outputs:
  compare: [AVLR, GMWM]
  level: 0.7
