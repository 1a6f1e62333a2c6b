# speckle projector: baseline along the IR camera x axis (m), reference plane distance z0 (m),
# reference image (16-bit PNG) recorded at z0, relative to this file. baseline and z0 are
# NOMINAL (the paper gives neither; see config/rig/README.md). The shipped reference is the
# synthetic camera's (Astra pattern on a white wall at z0); record your own with
# calibration_service.
baseline: 0.04
z0: 0.6
reference: reference.png
