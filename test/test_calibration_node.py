"""calibration_service end to end over DDS on the synthetic camera (scene 'board')."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo
from std_srvs.srv import Trigger

from stereofas_ros.camera import (
    default_rig_dir,
    load_camera_model,
    load_extrinsics,
    load_projector,
    load_rig,
    save_camera_model,
)
from stereofas_ros.depth import load_reference_png
from stereofas_ros.errors import StereofasError
from stereofas_ros.nodes.calibration_service import CalibrationService, reference_z0
from stereofas_ros.nodes.camera_driver import CameraDriver
from stereofas_ros.sources import SceneKind, SyntheticCamera, SyntheticConfig


def call(node: Node, name: str, timeout: float = 30.0) -> Trigger.Response:
    client = node.create_client(Trigger, name)
    try:
        assert client.wait_for_service(timeout_sec=10.0), name
        fut = client.call_async(Trigger.Request())
        assert wait_until(fut.done, timeout=timeout), name
        return fut.result()
    finally:
        node.destroy_client(client)


@pytest.fixture
def rig_nodes(ros_context, spinner, mt_spinner, tmp_path):
    driver = spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('synthetic.scene', value='board'), Parameter('fps', value=10.0),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'driver' / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'driver' / 'ir.yaml'))]))
    calib = mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib'))]))
    client = spinner.add(Node('client', context=ros_context))
    return driver, calib, client


def test_capture_calibrate_push(rig_nodes, tmp_path):
    driver, calib, client = rig_nodes
    infos = []
    client.create_subscription(CameraInfo, '/camera/rgb/camera_info', infos.append,
                               qos_profile_sensor_data)
    kept = 0
    for _ in range(25):
        resp = call(client, '/camera/calibration/capture')
        kept += resp.success
        if kept == 15:
            break
    assert kept == 15, resp.message
    assert '15 views kept' in resp.message and 'coverage' in resp.message
    resp = call(client, '/camera/calibration/calibrate', timeout=60.0)
    assert resp.success, resp.message
    truth = load_rig(default_rig_dir())
    for name, model in (('ir', truth.ir), ('rgb', truth.rgb)):
        got = load_camera_model(tmp_path / 'calib' / f'{name}.yaml')
        t, g = model.intrinsics, got.intrinsics
        assert abs(g.fx / t.fx - 1) < 0.005 and abs(g.fy / t.fy - 1) < 0.005, (name, g)
        assert abs(g.cx - t.cx) < 1.0 and abs(g.cy - t.cy) < 1.0, (name, g)
        # Distortion close: with the true K, the fitted distortion maps the whole image as
        # the true one does. (K's own errors are bounded just above: 0.5 % of f alone moves
        # an image corner by up to 1.9 px, so a whole-image bound on both together, 1.0 px
        # before, failed now and then on a capture whose focal error was within its bound,
        # while the fitted distortion was right.) The model is chosen by the views (issue
        # 12): the paper rig's undistorted IR gets k1 k2 only, so nothing extrapolates at the
        # corners.
        h, w = model.height, model.width
        u, v = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 25))
        px = np.stack([u, v], -1)
        same_k = replace(got, intrinsics=model.intrinsics)
        diff = np.linalg.norm(same_k.project(model.unproject(px, 1.0)) - px, axis=-1)
        assert diff.max() < 0.5, (name, diff.max())
        # The driver has the new values and publishes them.
        assert driver.models[name].intrinsics == g
    ext = load_extrinsics(tmp_path / 'calib' / 'extrinsics.yaml')
    rel = ext.compose(truth.T_rgb_from_ir.inverse())
    assert rel.rotation_angle_deg() < 0.1
    assert np.linalg.norm(ext.t - truth.T_rgb_from_ir.t) < 1e-3
    assert ext.parent == 'camera_rgb_optical_frame' and ext.child == 'camera_ir_optical_frame'
    new_fx = load_camera_model(tmp_path / 'calib' / 'rgb.yaml').intrinsics.fx
    assert wait_until(lambda: infos and infos[-1].k[0] == new_fx, timeout=5.0)

    # A second calibration with too few views leaves every file untouched.
    before = {p.name: p.read_bytes() for p in (tmp_path / 'calib').iterdir()}
    assert call(client, '/camera/calibration/reset').success
    for _ in range(3):
        call(client, '/camera/calibration/capture')
    resp = call(client, '/camera/calibration/calibrate', timeout=60.0)
    assert not resp.success and 'views' in resp.message
    assert {p.name: p.read_bytes() for p in (tmp_path / 'calib').iterdir()} == before


def give_views(calib: CalibrationService, n: int = 12) -> None:
    """Views of the synthetic board straight into the node (no capture over DDS)."""
    rig = load_rig(default_rig_dir())
    cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.BOARD, board_poses=n))
    board = calib.board()
    for i in range(n):
        f = cam.render(i)
        calib.views.append((board.detect(f.ir), board.detect(f.rgb)))
    calib.sizes = {'ir': (640, 400), 'rgb': (640, 480)}


def test_driver_that_refuses_rgb_keeps_the_previous_ir(ros_context, spinner, mt_spinner,
                                                       tmp_path):
    """The driver takes the IR calibration, then cannot write the RGB one (its file's folder
    is a file): the IR calibration is pushed back, in force and on disk, nothing is written
    and the reply says so."""
    rig = load_rig(default_rig_dir())
    ir_file = tmp_path / 'driver' / 'ir.yaml'
    old = replace(rig.ir, intrinsics=replace(rig.ir.intrinsics, fx=rig.ir.intrinsics.fx * 1.02))
    save_camera_model(ir_file, old)  # the driver's IR calibration: not the truth
    (tmp_path / 'blocker').write_text('a file, not a folder')
    driver = spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('synthetic.scene', value='plane'), Parameter('fps', value=5.0),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'blocker' / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(ir_file))]))
    calib = mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib')), Parameter('min_views', value=3)]))
    client = spinner.add(Node('client', context=ros_context))
    infos = []
    client.create_subscription(CameraInfo, '/camera/ir/camera_info', infos.append,
                               qos_profile_sensor_data)
    before = {s: driver.models[s] for s in ('ir', 'rgb')}
    assert before['ir'].intrinsics == load_camera_model(ir_file).intrinsics
    give_views(calib)
    assert wait_until(lambda: set(calib.driver.in_force) == {'ir', 'rgb'}, timeout=10.0)
    resp = call(client, '/camera/calibration/calibrate', timeout=60.0)
    assert not resp.success
    assert 'driver refused the rgb calibration' in resp.message, resp.message
    assert 'the new ir calibration had been applied and was restored' in resp.message
    assert 'nothing was written' in resp.message
    # The previous IR calibration is in force and in the driver's file again ...
    for got in (driver.models['ir'], load_camera_model(ir_file)):
        assert got.intrinsics == before['ir'].intrinsics
        assert got.distortion == before['ir'].distortion
    assert driver.models['rgb'] == before['rgb']
    fx = before['ir'].intrinsics.fx
    assert wait_until(lambda: infos and infos[-1].k[0] == fx, timeout=5.0)
    # ... the refused pair's IR calibration is the driver's .bak, as the reply says ...
    refused = load_camera_model(ir_file.with_name('ir.yaml.bak'))
    assert abs(refused.intrinsics.fx / rig.ir.intrinsics.fx - 1) < 0.005
    # ... and the calibration service wrote nothing.
    assert not (tmp_path / 'calib').exists() or not any((tmp_path / 'calib').iterdir())


def test_unwritable_output_dir_restores_both(ros_context, spinner, mt_spinner, tmp_path):
    """The driver takes both calibrations, then the files cannot be written: both are pushed
    back to the previous ones."""
    (tmp_path / 'blocker').write_text('a file, not a folder')
    driver = spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('synthetic.scene', value='plane'), Parameter('fps', value=5.0),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'driver' / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'driver' / 'ir.yaml'))]))
    calib = mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'blocker' / 'calib')),
        Parameter('min_views', value=3)]))
    client = spinner.add(Node('client', context=ros_context))
    before = {s: driver.models[s] for s in ('ir', 'rgb')}
    give_views(calib)
    assert wait_until(lambda: set(calib.driver.in_force) == {'ir', 'rgb'}, timeout=10.0)
    resp = call(client, '/camera/calibration/calibrate', timeout=60.0)
    assert not resp.success and 'calibration not written' in resp.message, resp.message
    for s in ('ir', 'rgb'):
        assert f'the new {s} calibration had been applied and was restored' in resp.message
        assert driver.models[s].intrinsics == before[s].intrinsics
        assert driver.models[s].distortion == before[s].distortion
        assert load_camera_model(tmp_path / 'driver' / f'{s}.yaml').intrinsics == \
            before[s].intrinsics


def test_driver_that_does_not_answer(ros_context, spinner, mt_spinner, tmp_path):
    calib = mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib')), Parameter('min_views', value=3),
        Parameter('timeout_s', value=1.0)]))
    client = spinner.add(Node('client', context=ros_context))
    resp = call(client, '/camera/calibration/capture')
    assert not resp.success and 'no synchronised' in resp.message  # nothing publishes
    # Give it views from the synthetic board directly, then calibrate without a driver.
    give_views(calib)
    resp = call(client, '/camera/calibration/calibrate', timeout=60.0)
    assert not resp.success and 'set_camera_info' in resp.message
    assert not (tmp_path / 'calib').exists() or not any((tmp_path / 'calib').iterdir())


def test_calibrate_without_views_and_with_a_wrong_size(ros_context, spinner, mt_spinner,
                                                        tmp_path):
    """No views: says 0 views and the min_views needed. Views at another size than the
    driver's IR stream: 'an IR calibration' (not 'a ir calibration'), nothing pushed."""
    spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('synthetic.scene', value='plane'), Parameter('fps', value=5.0),
        Parameter('ir.width', value=320), Parameter('ir.height', value=200),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'driver' / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'driver' / 'ir.yaml'))]))
    calib = mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib')), Parameter('min_views', value=4)]))
    client = spinner.add(Node('client', context=ros_context))
    resp = call(client, '/camera/calibration/calibrate')
    assert not resp.success
    assert resp.message == ('calibration failed: ir: expected at least 4 views (min_views; 3 to'
                            ' calibrate at all), got 0 views')
    give_views(calib)  # 640x400 IR views
    assert wait_until(lambda: set(calib.driver.in_force) == {'ir', 'rgb'}, timeout=10.0)
    resp = call(client, '/camera/calibration/calibrate', timeout=60.0)
    assert not resp.success
    assert resp.message.startswith('the driver would refuse the ir calibration: expected an IR'
                                   ' calibration for 320x200, got 640x400; nothing was pushed'), \
        resp.message
    assert not (tmp_path / 'calib').exists()


def test_reference_z0_comes_from_the_wall():
    fb = "the synthetic wall's distance, the driver's synthetic.distance_m"
    assert reference_z0(0.0, 0.6, 0.5) == (0.5, fb)
    assert reference_z0(0.5005, 0.6, 0.5) == (0.5, fb)
    with pytest.raises(StereofasError) as info:
        reference_z0(0.6, 0.6, 0.5)
    assert str(info.value) == ('expected the wall at reference.z0_m = 0.6 m, got the synthetic'
                               ' wall at synthetic.distance_m = 0.5 m: set one to the other')
    # A real camera: the wall's distance is not known; the reply says where it must stand.
    z0, why = reference_z0(0.0, 0.6, None)
    assert z0 == 0.6 and why.startswith("the projector YAML's z0: the wall must stand")
    assert reference_z0(0.7, 0.6, None) == (
        0.7, 'reference.z0_m: the wall must stand at this distance')


def test_capture_reference_labels_the_synthetic_wall(ros_context, spinner, mt_spinner,
                                                     tmp_path):
    """Defaults: the synthetic wall stands at synthetic.distance_m = 0.5 m, the projector YAML
    says z0 = 0.6 m. The reference is labelled 0.5 m; a reference.z0_m of 0.6 m, or a
    synthetic scene that is not a wall, is refused and leaves the file alone."""
    driver = spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('synthetic.scene', value='plane'),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))]))
    calib = mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib')),
        Parameter('reference.frames', value=3)]))
    client = spinner.add(Node('client', context=ros_context))
    assert load_projector(default_rig_dir() / 'projector.yaml').z0_m == 0.6
    assert driver.get_parameter('synthetic.distance_m').value == 0.5
    resp = call(client, '/camera/calibration/capture_reference')
    assert resp.success, resp.message
    assert "z0 = 0.5 m (the synthetic wall's distance" in resp.message
    written = tmp_path / 'calib' / 'projector.yaml'
    assert load_projector(written).z0_m == 0.5
    before = written.read_bytes()

    calib.set_parameters([Parameter('reference.z0_m', value=0.6)])
    resp = call(client, '/camera/calibration/capture_reference')
    assert not resp.success
    assert resp.message == ('reference not captured: expected the wall at reference.z0_m ='
                            ' 0.6 m, got the synthetic wall at synthetic.distance_m = 0.5 m:'
                            ' set one to the other')
    calib.set_parameters([Parameter('reference.z0_m', value=0.0)])
    driver.set_parameters([Parameter('synthetic.scene', value='face')])
    resp = call(client, '/camera/calibration/capture_reference')
    assert not resp.success
    assert resp.message == ("reference not captured: expected the synthetic camera to show a"
                            " wall (scene 'plane'), got scene 'face': set synthetic.scene:=plane"
                            ' on /camera/camera_driver')
    assert written.read_bytes() == before


def _capture_reference(ros_context, spinner, mt_spinner, tmp_path, frames: int):
    """The driver shows a wall at z0 = 0.6 m; calibration/capture_reference records it.
    Returns the projector YAML it wrote."""
    spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('synthetic.scene', value='plane'), Parameter('synthetic.distance_m', value=0.6),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))]))
    mt_spinner.add(CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib')),
        Parameter('reference.frames', value=frames), Parameter('reference.z0_m', value=0.6)]))
    client = spinner.add(Node('client', context=ros_context))
    resp = call(client, '/camera/calibration/capture_reference')
    assert resp.success, resp.message
    return load_projector(tmp_path / 'calib' / 'projector.yaml')


def test_capture_reference_reproduces_the_projector(ros_context, spinner, mt_spinner,
                                                    tmp_path):
    proj = _capture_reference(ros_context, spinner, mt_spinner, tmp_path, frames=10)
    truth = load_rig(default_rig_dir())
    assert proj.z0_m == 0.6 and proj.baseline_m == truth.projector.baseline_m
    captured = load_reference_png(proj.reference).astype(float)
    ideal = SyntheticCamera(truth).reference_image().astype(float)
    # Averaged noisy 8-bit frames against the noise-free reference: same pattern.
    assert np.corrcoef(captured.ravel(), ideal.ravel())[0, 1] > 0.99


def test_reference_capture_then_depth_calibration(ros_context, spinner, mt_spinner, tmp_path):
    """The node's reference, then walls at two more distances: f*b within 0.5 %, z0 within
    2 mm of the synthetic rig (issue 3's depth calibration on issue 5's capture)."""
    from stereofas_ros.camera import Projector
    from stereofas_ros.depth import calibrate_projector

    proj = _capture_reference(ros_context, spinner, mt_spinner, tmp_path, frames=8)
    reference = load_reference_png(proj.reference)
    truth = load_rig(default_rig_dir())
    walls = [(SyntheticCamera(truth, SyntheticConfig(scene=SceneKind.PLANE, distance_m=z))
              .render(0).speckle, z) for z in (0.45, 0.6, 0.9)]
    fit = calibrate_projector(walls, reference, truth.ir.intrinsics.fx,
                              Projector(0.05, 0.55, ''))  # a wrong start
    fb_true = truth.ir.intrinsics.fx * truth.projector.baseline_m
    assert abs(fit.fb / fb_true - 1) < 0.005, fit
    assert abs(fit.z0_m - truth.projector.z0_m) < 0.002, fit
