# camera_driver parameters, the node's defaults
# (ros2 run stereofas_ros camera_driver --ros-args --params-file camera_driver.yaml).
# The same names serve the one-process `acquisition` node: launch/acquisition.launch.py gives
# it camera_driver.yaml, speckle_depth.yaml, d2c_aligner.yaml and session_recorder.yaml
# together, so a key two of them share holds the same value in both. The QoS parameters
# (qos.*, sub_qos.*) differ per node and are left at each node's default (REP 2003).
/**:
  ros__parameters:
    source: synthetic                 # synthetic | opencv | orbbec (read-only)
    fps: 30.0                         # capture rate (Hz)
    rgb.width: 640
    rgb.height: 480
    ir.width: 640                     # IR and speckle stream size (the sensor: 1280x800)
    ir.height: 400
    ir.encoding: mono8                # mono8 | mono16 (10-bit values)
    rgb.frame_id: camera_rgb_optical_frame
    ir.frame_id: camera_ir_optical_frame
    camera_name: stereofas            # prefix of the calibration file names
    calibration.rig_dir: ''           # rig folder; empty: the shipped default (the paper module)
    rgb.camera_info_url: ''           # empty: $ROS_HOME/camera_info/<camera_name>_rgb.yaml
    ir.camera_info_url: ''            # empty: $ROS_HOME/camera_info/<camera_name>_ir.yaml
    synthetic.material: live          # live | print | replay | silicone_mask | resin_mask
    synthetic.scene: face             # face | plane | board (calibration.launch.py: board)
    synthetic.distance_m: 0.5
    synthetic.seed: 0
    synthetic.motion: true
    synthetic.loop_frames: 0
    synthetic.pattern: astra          # astra | random | a PNG path
    synthetic.board: circles          # scene 'board': circles | acircles | chessboard | charuco
    synthetic.board_cols: 7
    synthetic.board_rows: 6
    synthetic.board_spacing_m: 0.03
    opencv.rgb_device: '0'            # source opencv: device (0, /dev/video2), video or rgb_%04d.png
    opencv.ir_device: '1'             # source opencv: the same for IR
    opencv.rgb_fourcc: ''             # source opencv: device pixel format, e.g. MJPG; empty: its own
    opencv.ir_fourcc: ''              # source opencv: e.g. GREY, 'Y16 ', YUYV
    opencv.ir_format: auto            # source opencv: auto | Y8 | Y16 | YUYV
    opencv.ir_bits: 10                # source opencv: significant bits of 16-bit IR
    opencv.pair_tolerance_s: 0.0      # source opencv: pairing tolerance; 0: half a frame
    depth.source: software            # software (speckle matcher) | device (source orbbec)
    orbbec.playback_file: ''          # source orbbec: an SDK recording (.bag); empty: live
    orbbec.serial: ''                 # source orbbec: device serial; empty: the first one
    orbbec.rate: 1.0                  # source orbbec: playback rate
    orbbec.loop: false                # source orbbec: play the recording again at its end
    orbbec.extensions_dir: ''         # source orbbec: SDK extensions; empty: none loaded
    diagnostics.period_s: 1.0
    diagnostics.latency_budget_ms: 100.0
