# RGB camera at the 640x480 stream resolution: the paper's Table 3 (1280x960) scaled by 0.5,
# distortion Table 7 in OpenCV order (k1, k2, p1, p2, k3). See config/rig/README.md.
image_width: 640
image_height: 480
camera_name: rgb
camera_matrix:
  rows: 3
  cols: 3
  data: [452.916, 0.0, 327.1935, 0.0, 452.916, 240.0355, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0595024, -0.0776618, -0.000618483, 0.0, 6.60556e-05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [452.916, 0.0, 327.1935, 0.0, 0.0, 452.916, 240.0355, 0.0, 0.0, 0.0, 1.0, 0.0]
