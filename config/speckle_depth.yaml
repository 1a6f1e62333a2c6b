# speckle_depth parameters, the node's defaults (the matcher's: pipeline.params.MatcherConfig).
# Also read by the one-process `acquisition` node (see camera_driver.yaml).
/**:
  ros__parameters:
    mode: monocular                   # monocular (speckle vs reference) | binocular
    projector_file: ''                # projector YAML (baseline, z0, reference); empty: the rig's
    reference: ''                     # reference speckle PNG; empty: the projector YAML's
    baseline_m: 0.0                   # 0: from the projector YAML
    z0_m: 0.0                         # 0: from the projector YAML
    doffs: 0.0                        # binocular: cx_right - cx_left (px)
    opencv_threads: 1
    block_size: 11
    min_disparity: -32
    num_disparities: 96
    uniqueness_ratio: 5
    texture_threshold: 1.0
    speckle_window: 100
    speckle_range: 1.0
    lr_check: 1.0
    binocular_method: sgbm            # binocular mode: sgbm (semi-global) | speckle
    max_residual: 0.3
    min_depth_m: 0.15
    max_depth_m: 6.0
    threads: 1
    max_image_size: 8192              # px, larger images / camera_info refused
    diagnostics.period_s: 1.0
    diagnostics.latency_budget_ms: 100.0
