# X_camera_rgb_optical_frame = R * X_camera_ir_optical_frame + t; rotation row-major, translation in metres
# R: the paper's Table 4 made orthonormal (SVD: R = U V^T); t: Table 5 (mm) in metres.
# See config/rig/README.md.
parent: camera_rgb_optical_frame
child: camera_ir_optical_frame
rotation: [0.9999948315138705, -0.0024041913628250083, 0.002134668460602941, 0.002397927807339599, 0.9999928268317954, 0.002931932329786634, -0.002141702074650638, -0.0029267983952741216, 0.9999934234600631]
translation: [-0.00984032, 1.15723e-06, -0.000568239]
