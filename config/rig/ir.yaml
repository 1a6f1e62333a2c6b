# IR (960 nm) camera at the 640x400 stream resolution: the paper's Table 2 (1280x800) scaled
# by 0.5, distortion Table 6 (zero). fy/fx = 1.050 as printed: check. See config/rig/README.md.
image_width: 640
image_height: 400
camera_name: ir
camera_matrix:
  rows: 3
  cols: 3
  data: [452.916, 0.0, 323.1625, 0.0, 475.6415, 191.8325, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [452.916, 0.0, 323.1625, 0.0, 0.0, 475.6415, 191.8325, 0.0, 0.0, 0.0, 1.0, 0.0]
