# calibration_service parameters, the node's defaults.
/**:
  ros__parameters:
    board: circles                    # circles (the paper's ring board) | acircles | chessboard | charuco
    board_cols: 7
    board_rows: 6
    board_spacing_m: 0.03
    board_ring: true
    min_views: 10
    model: auto                       # distortion model: auto (chosen by held-out error) | k1k2 | k1k2p | full | rational
    max_rms_px: 1.0
    force: false
    output_dir: ''                    # empty: $ROS_HOME/stereofas_calibration
    push_to_driver: true
    timeout_s: 5.0
    reference.frames: 30
    reference.z0_m: 0.0               # 0: the projector YAML's z0
    projector_file: ''
    driver_node: camera_driver
