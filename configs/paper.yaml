# The paper's experiment (§IV), simulated: a plane with photographs laid in a U,
# a camera 0.3 m above it; the initial and desired views (top left, top right)
# share no feature and the straight line between them crosses the bare plane.
# Keys not given here keep their documented defaults (README, "Config reference").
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
  name: paper
  initial: {xyz: [-0.24, 0.14, 0.30], yaw_deg: 0.0}
  desired: {xyz: [0.24, 0.14, 0.30], yaw_deg: 0.0}
