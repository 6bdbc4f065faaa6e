# A user-written calibration method beside the built-in ones: the ADIS16405 MEMS IMU (built-in model) as the
# truth, a 1 h synthetic static recording of it fitted by GMWM, AVLR, maximum likelihood and the Allan-variance
# bias-instability calibrator of experiments/plugin_example.py (named as "module:function" and imported when
# its cells run), then Monte-Carlo runs of a 5-minute figure-eight flight with a 60 s GNSS outage, every
# filter on the same recording and the same noise, each compared with GMWM.
#   PYTHONPATH=experiments torchins run configs/plugin_comparison.yaml --out out/plugin_comparison
# (experiments/ on the Python path so that `plugin_example` imports; without it the AllanBI cells fail with
# the import error and the other cells finish.)
name: plugin_comparison
trajectory:
  generator: figure_eight
  duration: 300            # s
  freq: 100                # Hz
gnss:
  rate: 1                  # Hz
  sigma_h: 1.0             # m
  sigma_v: 2.0             # m
  outages: [[150, 210]]    # s
truth:
  gyro: "sensor:adis16405"
  accel: "sensor:adis16405"
calibration:
  methods:
    - gmwm
    - avlr
    - mle                  # maximum likelihood, with the structures of the gmwm section
    - {method: "plugin_example:allan_bias_instability", name: AllanBI, options: {width: 4.0}}
  duration: 3600           # s: 1 h synthetic static recording sampled from the true model
  gmwm: {gyro: "WN + RW + 2*AR1", accel: "WN + RW + 2*AR1", n_starts: 100}
  max_tau_c: recording
n_runs: 200
seed: 17
output_rate: 1             # Hz
outputs:
  reference: GMWM          # relative errors of every other filter against GMWM
  level: 0.7
