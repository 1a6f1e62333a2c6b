# session_recorder parameters, the node's defaults
# (ros2 run stereofas_ros session_recorder --ros-args --params-file session_recorder.yaml).
# Also read by the one-process `acquisition` node (see camera_driver.yaml).
/**:
  ros__parameters:
    output_dir: sessions              # one folder per session in here
    topics: [auto]                    # [auto]: every stereofas topic that exists
    autostart: false                  # the launch files' record:=true sets it
    subject_id: anonymous
    attack_type: live                 # live | print | replay | paper_mask | silicone_mask | resin_mask
    pai_id: ''
    lighting: ''
    distance_m: 0.0                   # m, 0: unknown
    operator: ''
    notes: ''
    calibration.rig_dir: ''           # copied into the session; empty: the shipped default
    calibration.files: ['']
    pipeline.depth_node: speckle_depth
    pipeline.align_node: d2c_aligner
    outage.periods: 5.0               # silent this many periods (or a new publisher): an outage
    diagnostics.period_s: 1.0
    diagnostics.latency_budget_ms: 100.0
