# The mobile robot of configs/mobile.yaml with a *taught route* as its image base, as visual
# teach-and-repeat builds one (docs/mobile.md): the robot was driven down the left branch of
# the U of photos, across the bottom, up the right branch, back across the top (bare floor),
# down the left branch again and along the bottom to its middle, turning on the spot at the
# corners, taking a view every 6 cm (and every 30 degrees of a turn). The task starts where
# the route starts and ends where it ends: repeating the route is 2.3 m; the graph links the
# two passes, so the image path takes the shortcut (down and along, 0.6 m), and the
# potential, which need not pass through the views, leaves the route at its corners
# (benchmarks/route_shortcut.py).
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
  mode: route
  # the axle centre's waypoints; the camera is 8 cm ahead of it
  route_waypoints_m:
    - [-0.25, 0.22]
    - [-0.25, -0.15]
    - [0.25, -0.15]
    - [0.25, 0.18]
    - [-0.25, 0.18]
    - [-0.25, -0.15]
    - [0.0, -0.15]
  route_step_m: 0.06
  route_turn_step_deg: 30.0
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
  name: mobile-route
  # the route's first and last views: heading -y at the top left, +x at the bottom middle
  initial: {xyz: [-0.25, 0.14, 0.30], yaw_deg: -180.0}
  desired: {xyz: [0.08, -0.15, 0.30], yaw_deg: -90.0}
