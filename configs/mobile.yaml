# A differential-drive robot on the floor (issue 15, docs/mobile.md): the photos of the
# paper's experiment lie on the floor as a U-shaped corridor; a small unicycle robot carries
# the camera 0.3 m above it, looking straight down, 8 cm ahead of its wheel axle. It starts
# at the top of the left branch heading down (-y) and must reach the top of the right
# branch heading up (+y): the initial and desired views share nothing and the straight line
# between them crosses the bare floor. The image base is the paper's grid (a memory not
# recorded as one route); configs/mobile-route.yaml has a taught route instead.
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
robot:
  kind: unicycle
  unicycle:
    camera_height_m: 0.30
    camera_tilt_deg: 0.0
    camera_forward_m: 0.08
    track_width_m: 0.16
    max_speed_mps: 0.05
    max_turn_rate_deg_s: 30.0
    max_wheel_speed_mps: 0.07
    max_accel_mps2: 0.25
    max_turn_accel_deg_s2: 180.0
servo:
  # the camera is 0.3 m above the floor: d̂ is the camera height (the robot knows it)
  plane_distance_m: 0.30
  potential:
    # L J_r has two columns (forward speed, turn rate), well conditioned: the damped inverse
    # that guards the 6-DOF camera (docs/servo.md) only starved the turn here (measured on
    # this task: lost the view with it, converged without; docs/mobile.md)
    damped: false
task:
  name: mobile
  # a camera view of the robot: at the camera height, yaw = heading - 90 deg
  initial: {xyz: [-0.24, 0.14, 0.30], yaw_deg: -180.0}
  desired: {xyz: [0.24, 0.14, 0.30], yaw_deg: 0.0}
