"""A session folder recorded from the synthetic camera without a ROS graph, as
``session_recorder`` leaves it: for tests, benchmarks and trying the offline tools."""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from stereofas_ros.bag import default_typestore, make_qos
from stereofas_ros.camera import (
    RIG_FILES,
    default_rig_dir,
    load_projector,
    load_rig,
    quaternion_from_matrix,
)
from stereofas_ros.contract import (
    BAG_DIR,
    DEFAULT_NAMESPACE,
    EXTRINSICS_TOPIC,
    IR_FRAME,
    RAW_TOPICS,
    RGB_FRAME,
    TRANSFORM,
    topic_type,
)
from stereofas_ros.offline.messages import (
    camera_info_message,
    encode,
    image_message,
    make_header,
)
from stereofas_ros.pipeline import PipelineParams
from stereofas_ros.session import (
    SessionMetadata,
    SessionWriter,
)
from stereofas_ros.sources import SyntheticCamera, SyntheticConfig


def record_synthetic_session(folder: str | os.PathLike[str], frames: int, *,
                             metadata: SessionMetadata | None = None,
                             rig_dir: str | os.PathLike[str] | None = None,
                             config: Any = None, fps: float = 30.0, ir_encoding: str = 'mono8',
                             start_ns: int = 1_765_516_812_000_000_000,
                             copy_reference: bool = False,
                             pipeline: PipelineParams | None = None) -> Path:
    """A session folder as ``session_recorder`` leaves it (``bag/``, ``session.yaml``,
    ``calibration/``), recorded from the synthetic camera without a ROS graph: ``frames``
    captures of rgb/, ir/ and speckle/ image_raw + camera_info under /camera, and the
    latched extrinsics, serialized with the typestore. Deterministic. Returns the bag folder.

    config: a :class:`~.synthetic.SyntheticConfig` (default: a live face at 0.5 m).
    copy_reference: also copy the reference PNG (the recorder copies only RIG_FILES).
    pipeline: stage parameters to record as the ones that ran (none: a session without them).
    """
    rig_path = Path(rig_dir) if rig_dir is not None else default_rig_dir()
    rig = load_rig(rig_path)
    cam = SyntheticCamera(rig, config or SyntheticConfig(fps=fps))
    meta = metadata or SessionMetadata.create(subject_id='synthetic-01', attack_type='live',
                                              distance_m=0.5, notes='synthetic session')
    writer = SessionWriter.in_folder(folder, meta)
    writer.update(started=datetime.now(timezone.utc))
    t = default_typestore().types

    ns = f'/{DEFAULT_NAMESPACE}'
    with writer.open_bag(background=False) as bag:
        latched = make_qos('reliable', 'transient_local', depth=1)
        bag.add_topic(f'{ns}/{EXTRINSICS_TOPIC}', TRANSFORM, [latched])
        for rel in RAW_TOPICS:
            bag.add_topic(f'{ns}/{rel}', topic_type(rel), [make_qos('best_effort')])
        ext = rig.T_rgb_from_ir
        q = quaternion_from_matrix(ext.R)
        tf = t[TRANSFORM](
            header=make_header(start_ns - 1_000_000, ext.parent), child_frame_id=ext.child,
            transform=t['geometry_msgs/msg/Transform'](
                translation=t['geometry_msgs/msg/Vector3'](x=float(ext.t[0]), y=float(ext.t[1]),
                                                          z=float(ext.t[2])),
                rotation=t['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3])))
        bag.write(f'{ns}/{EXTRINSICS_TOPIC}', start_ns - 1_000_000, encode(tf, TRANSFORM))
        period = round(1e9 / fps)
        for i in range(frames):
            f = cam.render(i)
            stamp = start_ns + i * period
            ir, speckle = f.ir, f.speckle
            if ir_encoding == 'mono16':
                ir, speckle = ir.astype(np.uint16) << 2, speckle.astype(np.uint16) << 2
            h_rgb, h_ir = make_header(stamp, RGB_FRAME), make_header(stamp, IR_FRAME)
            items = [
                ('rgb/camera_info', camera_info_message(rig.rgb, h_rgb)),
                ('rgb/image_raw', image_message(f.rgb, 'rgb8', h_rgb)),
                ('ir/camera_info', camera_info_message(rig.ir, h_ir)),
                ('ir/image_raw', image_message(ir, ir_encoding, h_ir)),
                ('speckle/camera_info', camera_info_message(rig.ir, h_ir)),
                ('speckle/image_raw', image_message(speckle, ir_encoding, h_ir)),
            ]
            for k, (rel, data) in enumerate(items):
                bag.write(f'{ns}/{rel}', stamp + 2_000_000 + k * 200_000, data)
        stats = bag.stats
    files = [rig_path / f for f in RIG_FILES.values()]
    if copy_reference:
        files.append(Path(load_projector(rig_path / RIG_FILES['projector']).reference))
    writer.copy_calibration(files)
    if pipeline is not None:
        writer.set_pipeline(pipeline.to_dict(), 'given to record_synthetic_session')
    writer.finish({name: {'type': s.msgtype, 'count': s.count, 'dropped': 0,
                          'first_ns': s.first_ns, 'last_ns': s.last_ns}
                   for name, s in stats.items()})
    return writer.folder / BAG_DIR
