# The paper's law alone on the paper's task (configs/paper.yaml): every safeguard this
# project adds to §III-B is switched off — the plain pseudo-inverse L⁺, every point of
# M_{i*} in the potential's sum (the visible ones too), uniform DOF weights, no
# appearance term, no stall fix (next sets), no escalation, convergence on one estimate
# (no hold rule), no visibility rule (every point in front of the camera is visible).
# Its own task name keeps its path and runs apart: plan-path, then servo-sim, with it.
scene:
  background_grey: 128
  background_texture_amplitude: 2.0
  texture_px_per_m: 2000.0
camera:
  width: 640
  height: 480
  fx: 600.0
  fy: 600.0
  noise_sigma_grey: 0.0
base:
  mode: grid
  x_range_m: [-0.26, 0.26]
  y_range_m: [-0.16, 0.16]
  spacing_m: 0.08
  heights_m: [0.30]
  yaw_jitter_deg: 10.0
  tilt_max_deg: 5.0
  seed: 0
task:
  name: paper-law
  initial: {xyz: [-0.24, 0.14, 0.30], yaw_deg: 0.0}
  desired: {xyz: [0.24, 0.14, 0.30], yaw_deg: 0.0}
servo:
  perception:
    visibility_rule: false
  potential:
    damped: false
    attract: all
    weighted: false
    appearance: false
    next_sets: false
    escalation: false
  final:
    hold: false
