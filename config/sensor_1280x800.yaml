# The module's sensor mode: IR and speckle at the sensor's 1280x800, RGB at 1280x960, 15 fps.
# Not a node's defaults: give it after them, to any node of the acquisition graph
#   ros2 launch stereofas_ros acquisition.launch.py params_file:=<share>/config/sensor_1280x800.yaml
#   ros2 run stereofas_ros acquisition --ros-args --params-file <this file>
# (a node takes the names it has). threads / opencv_threads: the depth matcher in two bands and
# OpenCV's own two threads, which shorten the latency at this size (bench_live.py
# --params-file config/sensor_1280x800.yaml: aligned p95 76-82 ms in three rounds, against
# 87-97 ms with 1 and 1, for ~0.1 core more); at 640x400 one of each is the better choice.
/**:
  ros__parameters:
    fps: 15.0
    ir.width: 1280
    ir.height: 800
    rgb.width: 1280
    rgb.height: 960
    threads: 2
    opencv_threads: 2
