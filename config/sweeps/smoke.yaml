# A tiny sweep for the tests: 2 delays x 2 noise levels x 2 variants, 12 s each (seconds in all).
name: smoke
scenario: ../scenarios/paper.yaml
mode: grid
set:
  duration_s: 12
  settle_s: 2
axes:
  delay_s: [0, 0.1]
  noise_peak_m: [0, 0.1]
  variant: [paper, enhanced]
heatmap: {x: delay_s, y: noise_peak_m, value: rms_error_m, by: variant}
