# Issue 12: the robot you might have. A random sample of the plant and of the controller's soil
# estimates around the model, with estimate delay and noise, on all four shipped trajectories.
# Each draw samples, uniformly:
#   plant_mass_scale     plant.robot.m = scale x robot.m (the controller's model, 116 kg): 0.8-1.3
#   plant_inertia_scale  plant.robot.I = scale x robot.I (20 kg m^2): 0.8-1.5
#   mu_hat_scale         controller.mu_hat = scale x the truth: 0.5-1.5
#   f_r_hat_scale        controller.f_r_hat = scale x the truth: 0.5-1.5
#   delay_s              sensors.estimates.delay_s: 0-0.15 s
#   noise_peak_m         sensors.estimates.X.peak and Y.peak: 0-0.1 m (uniform in [-peak, peak])
#   seed                 sensors.seed: 0-999
# The truth of the soil is the base scenario's own controller.mu_hat / f_r_hat (0.895 / 0.1, the
# soil the paper's estimates describe; the plant's terrain is the scenario's, unchanged): a scale of
# 1 is the paper's estimate, 0.5 and 1.5 are estimates off by half. Each point's results carry the
# value set (plant.robot.m, ...) and its overrides, so it reproduces with rtctl sim SCENARIO --set ...
# 320 draws, one run each, balanced: draw i runs the (i mod 8)-th of the 4 scenarios x 2 variants
# (cycle), so each scenario (paper 50 s, circle 40 s, figure8 80 s, spline-from-rest 30 s, each with
# its own initial state and duration) runs 40 draws with each variant. Not paired: both variants at
# every draw (cross: {variant: [paper, enhanced]}, 640 runs) takes ~1.7 x the CPU (an enhanced run
# ~3-4 s, a paper run ~1 s, ~0.4 s when it diverges early) and does not fit the issue's 10 minutes
# on 2 cores; on a Dask cluster (--scheduler), move variant to cross: for the paired comparison.
# The table: per variant and delay band (0-60 ms, 60-150 ms, the aims' bands); the aims' counts:
# python tools/mismatch_report.py OUT/results.json.
name: robot-mismatch
mode: random
samples: 320
seed: 12
axes:
  plant_mass_scale: {min: 0.8, max: 1.3}
  plant_inertia_scale: {min: 0.8, max: 1.5}
  mu_hat_scale: {min: 0.5, max: 1.5}
  f_r_hat_scale: {min: 0.5, max: 1.5}
  delay_s: {min: 0.0, max: 0.15}
  noise_peak_m: {min: 0.0, max: 0.1}
  seed: {min: 0, max: 999}
cycle:
  scenario: [paper, circle, figure8, spline-from-rest]
  variant: [paper, enhanced]
heatmap: {x: delay_s, y: plant_mass_scale, value: rms_error_m, by: variant, bins: [0.0, 0.06, 0.15]}
