# Which IMU for my mission: the same fixed-wing survey flight (10 min, 100 Hz) with a 60 s GNSS outage, the IMU
# errors drawn from a built-in sensor model (torchins.sensors) and the filter given that same model, so the
# errors show what the sensor itself allows and the NEES / coverage that the filter is consistent with it.
# One instance per built-in sensor (the iMAR has gyroscopes only: it flies with the LN200 accelerometers), all on
# the same seed, hence the same underlying normals:
#   torchins run configs/imu_comparison.yaml --out out/imu_comparison
# experiments/imu_comparison.py runs this study and the error budget of each instance.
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
instances:
  parameters:
    imu: [KVH1750, LN200, iMAR (LN200 accel.), NavChip, ADIS16405]   # labels of the report and figures
    gyro_imu: [kvh1750, ln200, imar, navchip, adis16405]
    accel_imu: [kvh1750, ln200, ln200, navchip, adis16405]
  axis: imu
truth:
  gyro: "sensor:{gyro_imu}"
  accel: "sensor:{accel_imu}"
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
