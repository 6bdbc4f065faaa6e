# Which IMU for my mission: the same fixed-wing survey flight (10 min, 100 Hz) with a 60 s GNSS outage, the IMU
# errors drawn from a built-in sensor model (torchins.sensors) and the filter given that same model, so the
# errors show what the sensor itself allows and the NEES / coverage that the filter is consistent with it.
# The file names one sensor; experiments/imu_comparison.py flies every built-in one by overriding the truth:
#   torchins run configs/imu_comparison.yaml --out out/imu_comparison/navchip \
#       --set truth.gyro=sensor:navchip --set truth.accel=sensor:navchip
# (the iMAR has gyroscopes only: its runs take the LN200 accelerometers, truth.accel=sensor:ln200).
name: imu_comparison
trajectory:
  generator: fixed_wing_survey
  duration: 600            # s
  freq: 100                # Hz
gnss:
  rate: 1                  # Hz
  sigma_h: 1.0             # m
  sigma_v: 2.0             # m
  outages: [[300, 360]]    # s: one 60 s outage in the middle
truth:
  gyro: "sensor:kvh1750"
  accel: "sensor:kvh1750"
filters:
  true model: truth        # the filter knows the sensor's model
initial:
  position: 1.0            # m
  velocity: 0.1            # m/s
  attitude: 0.01           # rad
n_runs: 150
seed: 2024
output_rate: 1             # Hz
outputs:
  level: 0.7
  windows: {converge: 60, after: 60}
