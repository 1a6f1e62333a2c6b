"""Loading the Orbbec SDK (pyorbbecsdk2) and its one process-wide set-up, safely.

What the SDK does by default and what is changed here, before any ``Context`` exists:

- it enumerates network cameras (GVCP broadcasts on every interface): a configuration file
  with ``EnumerateNetDevice`` false is given to the Context, and enumeration is switched off
  on it as well;
- it writes ``./Log/OrbbecSDK.log.txt`` into the working directory and prints to the
  console: the console log is off and the file log (warnings and errors only) goes to a
  temporary folder, removed when the source closes (a Python log callback is not used: the
  SDK calls it from its own threads, also while the interpreter shuts down, which aborts
  the process);
- it loads the proprietary libraries of its ``extensions/`` folder (licensed with Orbbec
  hardware only): the extensions directory is an empty folder unless one is given;
- without a configuration file it reads ``OrbbecSDKConfig.xml`` from the working directory:
  it is always given one.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from stereofas_ros.errors import DeviceError

INSTALL_HINT = (
    "source 'orbbec' needs the Orbbec SDK's Python wheel: pip install --no-deps"
    " pyorbbecsdk2==2.1.2 (requirements/orbbec.txt; its declared dependencies pin numpy<2"
    ' and pull open3d, pygame and av, which it does not need here)')
LOG_WARN, LOG_OFF = 2, 5  # the configuration file's levels WARN and OFF
# The configuration entries set here: (path below <Config>, value).
SAFE_CONFIG = (
    ('Log/FileLogLevel', str(LOG_WARN)),
    ('Log/ConsoleLogLevel', str(LOG_OFF)),
    ('Device/EnumerateNetDevice', 'false'),
)


def import_sdk() -> ModuleType:
    """The ``pyorbbecsdk`` module, or a DeviceError with the one line that says how to
    install it."""
    try:
        import pyorbbecsdk
    except ImportError as exc:
        raise DeviceError(f'{INSTALL_HINT} ({exc})') from None
    return pyorbbecsdk


def safe_config(template: Path, log_dir: Path) -> str:
    """The SDK's own configuration file with logging off, the log folder ``log_dir`` and no
    network enumeration, as XML text."""
    try:
        tree = ET.parse(template)
    except (OSError, ET.ParseError) as exc:
        raise DeviceError(f'expected the SDK configuration {template}, got {exc}') from None
    root = tree.getroot()
    for path, value in (*SAFE_CONFIG, ('Log/OutputDir', str(log_dir))):
        node = root
        for part in path.split('/'):
            child = node.find(part)
            node = child if child is not None else ET.SubElement(node, part)
        node.text = value
    return ET.tostring(root, encoding='unicode')


@dataclass
class SdkContext:
    """The SDK module and the Context made the safe way; keep it while a device is open."""

    sdk: ModuleType
    context: Any
    folder: tempfile.TemporaryDirectory[str]  # config, empty extensions, log folder

    def close(self) -> None:
        self.context = None
        self.folder.cleanup()


def open_context(extensions_dir: str = '') -> SdkContext:
    """Import the SDK and make its Context with the set-up of the module docstring.

    ``extensions_dir``: '' loads no extension (an empty folder); a path opts in to the
    libraries there (the SDK's ``extensions/`` folder, with Orbbec hardware)."""
    sdk = import_sdk()
    folder = tempfile.TemporaryDirectory(prefix='stereofas-orbbec-')
    base = Path(folder.name)
    (base / 'extensions').mkdir()
    (base / 'log').mkdir()
    config = base / 'OrbbecSDKConfig.xml'
    template = Path(str(sdk.__file__)).parent / 'config' / 'OrbbecSDKConfig.xml'
    config.write_text(safe_config(template, base / 'log'))
    ctx = sdk.Context
    level = sdk.OBLogLevel
    ctx.set_logger_to_console(level.NONE)
    ctx.set_logger_to_file(level.WARNING, str(base / 'log'))
    ctx.set_extensions_directory(extensions_dir or str(base / 'extensions'))
    try:
        context = ctx(str(config))
        context.enable_net_device_enumeration(False)
    except Exception as exc:  # the SDK's OBError and RuntimeError
        folder.cleanup()
        raise DeviceError(f'expected the Orbbec SDK to start, got {exc}') from None
    return SdkContext(sdk, context, folder)
