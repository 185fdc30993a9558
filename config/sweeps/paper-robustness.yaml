# Issue 6: how the paper's controller and the enhanced variant degrade with estimate delay and
# bounded position noise (uniform in [-peak, peak] m on X and on Y), on the paper scenario.
# 5 delays x 4 noise levels x 2 variants x 3 seeds = 120 runs of 50 s; the table and heatmaps
# average over the seeds (mean RMS, worst max, diverged runs counted).
name: paper-robustness
scenario: ../scenarios/paper.yaml
mode: grid
axes:
  delay_s: [0, 0.03, 0.06, 0.1, 0.15]
  noise_peak_m: [0, 0.05, 0.1, 0.2]
  variant: [paper, enhanced]
  seed: [0, 1, 2]
heatmap: {x: delay_s, y: noise_peak_m, value: rms_error_m, by: variant}
