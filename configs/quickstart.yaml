# Built-in quickstart: a 2-minute figure-eight flight, MEMS-like IMU, one 30 s GNSS outage.
# Compares a filter that knows the true noise model with one that models white noise only.
# Runs in about 6 s on a 2-core CPU (the first run also compiles the CPU kernels):  torchins run quickstart
name: quickstart
trajectory:
  generator: figure_eight
  duration: 120          # s
  freq: 100              # IMU rate, Hz
gnss:
  rate: 1                # Hz
  sigma_h: 1.0           # m
  sigma_v: 2.0           # m
  outages: [[60, 90]]    # s
truth:                   # discrete, per-sample parameters at 100 Hz
  # gyro: white noise 1e-3 rad/s per sample + Gauss-Markov bias, tau_c = 100 s, sd 1e-3 rad/s
  gyro: "WN(sigma2=1e-6) + AR1(phi=0.9999000049998333, sigma2=1.9998e-10)"
  # accel: white noise 1e-2 m/s^2 per sample + Gauss-Markov bias, tau_c = 100 s, sd 5e-3 m/s^2
  accel: "WN(sigma2=1e-4) + AR1(phi=0.9999000049998333, sigma2=4.9995e-09)"
filters:
  true model:
    gyro: "WN(sigma2=1e-6) + AR1(phi=0.9999000049998333, sigma2=1.9998e-10)"
    accel: "WN(sigma2=1e-4) + AR1(phi=0.9999000049998333, sigma2=4.9995e-09)"
  white noise only:
    gyro: "WN(sigma2=1e-6)"
    accel: "WN(sigma2=1e-4)"
initial:
  position: 1.0          # m
  velocity: 0.1          # m/s
  attitude: 0.01         # rad
n_runs: 200
seed: 0
output_rate: 1           # Hz
