# Written by `trtm-bench gap`: the simulator parameters of the extended model.
# Named causes: depth_calibration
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
