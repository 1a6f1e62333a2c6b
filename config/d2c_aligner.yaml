# d2c_aligner parameters, the node's defaults (D2C: pipeline.params.AlignParams).
# Also read by the one-process `acquisition` node (see camera_driver.yaml).
/**:
  ros__parameters:
    sync.slop: 0.0                    # pairing tolerance (s); 0: exact stamps
    sync.queue_size: 10
    extrinsics.file: ''               # T_rgb_from_ir YAML; empty: the extrinsics/ir_to_rgb topic
    fill_upsampling_holes: true
    hole_fill_max_area: 0             # 0: off
    ir_bits: 10                       # significant bits of a mono16 IR image
    max_image_size: 8192              # px, larger images / camera_info refused
    diagnostics.period_s: 1.0
    diagnostics.latency_budget_ms: 100.0
