"""Running the console: its command-line options, the ROS bridge spun in a thread, the
acquisition started as a child process when no recorder runs, and the web server (what
``console`` and ``stereofas console`` run)."""

from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.dds import apply_default_dds_profile

FIND_RECORDER_S = 3.0  # how long to look for a running recorder before starting one


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument('--port', type=int, default=8080, help='HTTP port (default 8080)')
    p.add_argument('--host', default='127.0.0.1', help='address to bind (default loopback;'
                   ' any other needs the printed token in the URL)')
    p.add_argument('--protocol', metavar='FILE', help='campaign protocol YAML (steps of attack'
                   ' type, PAI, lighting, distance, duration)')
    p.add_argument('--namespace', default='/camera', help='the camera namespace')
    p.add_argument('--output-dir', default='sessions', help='output_dir of the acquisition'
                   ' the console starts when none runs (default ./sessions)')
    p.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                   help='a parameter of the acquisition the console starts (YAML value,'
                   ' repeatable), e.g. fps=15 or synthetic.material=print')
    p.add_argument('--fps', type=float, default=5.0, help='live view rate (default 5)')
    p.add_argument('--attach-only', action='store_true',
                   help='never start an acquisition, wait for one')
    p.add_argument('--nice', type=int, default=10, help='scheduling niceness added to the'
                   ' console (after starting the acquisition, which keeps its own): on a'
                   ' busy machine the acquisition wins the CPU (default 10; 0: none)')


def is_loopback(host: str) -> bool:
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def lower_priority(n: int) -> None:
    """Add ``n`` to the niceness of every thread of this process (Linux keeps one per
    thread: the DDS and executor threads are already running); later threads inherit it."""
    tasks = Path('/proc/self/task')
    if not tasks.is_dir():
        os.nice(n)
        return
    for tid in (int(t) for t in os.listdir(tasks)):
        try:
            os.setpriority(os.PRIO_PROCESS, tid,
                           min(19, os.getpriority(os.PRIO_PROCESS, tid) + n))
        except OSError:  # the thread has ended
            continue


def acquisition_params(args: argparse.Namespace) -> dict[str, Any]:
    """The started acquisition's parameters: output_dir, a pre-rendered synthetic loop,
    then ``--param`` (which wins)."""
    params: dict[str, Any] = {'output_dir': str(Path(args.output_dir).resolve()),
                              'synthetic.loop_frames': 60}
    for item in args.param:
        name, sep, value = item.partition('=')
        if not sep or not name.strip():
            raise StereofasError(f'expected --param NAME=VALUE, got {item!r}')
        try:
            params[name.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise StereofasError(f'expected a YAML value in --param {item!r}: {exc}') \
                from None
    return params


def check_args(args: argparse.Namespace) -> None:
    if not 0 <= args.port <= 65535:
        raise StereofasError(f'expected --port in [0, 65535], got {args.port}')
    if not 0 <= args.nice <= 19:
        raise StereofasError(f'expected --nice in [0, 19], got {args.nice}')
    if not 0.2 <= args.fps <= 30:
        raise StereofasError(f'expected --fps in [0.2, 30], got {args.fps}')


def run(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    check_args(args)
    acquisition_params(args)  # a bad --param: one message before anything starts
    from stereofas_ros.console import Console, load_protocol, make_app

    protocol = load_protocol(args.protocol) if args.protocol else None
    apply_default_dds_profile()
    import rclpy
    from aiohttp import web
    from rclpy.executors import SingleThreadedExecutor

    from stereofas_ros.ros.console_bridge import ConsoleBridge
    from stereofas_ros.ros.launch import NodeProcess

    rclpy.init(args=['console', '--ros-args', *(ros_args or [])] if ros_args else None)
    bridge = ConsoleBridge(args.namespace)
    executor = SingleThreadedExecutor()
    executor.add_node(bridge)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    child: Any = None
    try:
        deadline = time.monotonic() + FIND_RECORDER_S
        while bridge.recorder(fresh=True) is None and time.monotonic() < deadline:
            time.sleep(0.2)
        if bridge.recorder(fresh=True) is None and not args.attach_only:
            params = acquisition_params(args)
            log = Path(tempfile.mkdtemp(prefix='stereofas_console_')) / 'acquisition.log'
            print(f'console: no recorder running; starting the acquisition on the'
                  f' {params.get("source", "synthetic")} camera (sessions in'
                  f' {params["output_dir"]}, log {log})', flush=True)
            child = NodeProcess('acquisition', params, namespace=args.namespace, log=log)
        if args.nice > 0:
            lower_priority(args.nice)  # after the child started: it keeps its own
        token = None if is_loopback(args.host) else secrets.token_urlsafe(16)
        console = Console(bridge, protocol, fps=args.fps)
        shown = f'[{args.host}]' if ':' in args.host else args.host
        url = f'http://{shown}:{args.port}/' + (f'?token={token}' if token else '')
        print(f'console: open {url}', flush=True)
        web.run_app(make_app(console, token), host=args.host, port=args.port, print=None,
                    access_log=None)
    finally:
        if child is not None:
            child.stop()
        stop.set()
        spinner.join(timeout=5)
        bridge.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
