# Written by `trtm-bench gap`: the simulator parameters of the extended model.
# Named causes: depth_calibration
named_causes:
- depth_calibration
cloth:
  areal_density: 0.33
  stretch_stiffness: 20000.0
  compression_ratio: 1.0
  shear_stiffness: 200.0
  bend_rigidity_warp: 4.0e-05
  bend_rigidity_weft: 4.0e-05
  damping: 1.0
  internal_damping: 20.0
  air_drag: 1.0
  rest_scale: 1.0
  crease: 0.0
  thickness: 0.005
  friction: 0.6
  self_friction: 0.4
  gravity: 9.81
  table_height: 0.0
gripper:
  slip: 0.0
sensor:
  depth_scale: 0.1
  depth_offset_m: 0.001333333333333333
  tilt_x: 0.0
  tilt_y: 0.0
  noise:
    name: depth_dependent
    a_m: 0.0
    b_per_m2: 0.0
    d0_m: 0.0
