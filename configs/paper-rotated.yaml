# The paper's experiment B (§IV-B, Fig. 8): the task of configs/paper.yaml with path
# images b and f (indices 1 and 5 from the path's start) replaced by their 180°
# in-plane rotations, as if the camera had turned about its optical axis at those
# base views. Written under its own task name, so both paths live in one workspace.
scene:
  background_grey: 128
  background_texture_amplitude: 2.0
  texture_px_per_m: 2000.0
camera:
  width: 640
  height: 480
  fx: 600.0
  fy: 600.0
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
  name: paper-rotated
  initial: {xyz: [-0.24, 0.14, 0.30], yaw_deg: 0.0}
  desired: {xyz: [0.24, 0.14, 0.30], yaw_deg: 0.0}
plan:
  rotate_images: ["1:180", "5:180"]
