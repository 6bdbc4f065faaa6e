# A car in a tunnel with its own aiding: the built-in urban drive (stops, 90-degree turns, a graded road) with a
# 60 s GNSS outage over a stop, the built-in ADIS16405 model (a GMWM fit of a real static recording) as the IMU's
# noise and as the filter's model, and beside GNSS a non-holonomic constraint, an odometer, a magnetometer
# heading and zero-velocity updates at the stops. experiments/car_aiding.py compares each aid alone.
#   torchins run configs/car_aiding.yaml --out out/car_aiding
#   torchins run configs/car_aiding.yaml --set 'aiding={nhc: {sigma: 0.1, rate: 10}}'   # one aid only
name: car_aiding
trajectory:
  generator: car_drive
  duration: 240            # s
  freq: 100                # Hz
gnss:
  rate: 1                  # Hz
  sigma_h: 1.5             # m, a car's receiver among buildings
  sigma_v: 3.0             # m
  outages: [[150, 210]]    # s: the tunnel, with a stop in it
aiding:
  nhc: {sigma: 0.1, rate: 10}                                  # m/s, Hz: no lateral or vertical body velocity
  odometer: {sigma: 0.05, rate: 10}                            # m/s, Hz: forward speed
  heading: {sigma_deg: 1.0, rate: 1}                           # a magnetometer: it works in the tunnel
  zupt: {sigma: 0.01, rate: 10, speed_threshold: 0.05}         # m/s, Hz, m/s: at the stops
truth:
  gyro: "sensor:adis16405"
  accel: "sensor:adis16405"
filters:
  true model: truth
initial: {position: 1.5, velocity: 0.1, attitude: 0.01}
n_runs: 100
seed: 2024
output_rate: 1
outputs:
  level: 0.7
