"""``stereofas console``: the operator's web page (see ``ros/console_main.py``)."""

from __future__ import annotations

from stereofas_ros.ros import console_main


def add_parser(sub) -> None:
    p = sub.add_parser('console', help='the operator console: a web page with live views, the'
                       ' session form, the campaign protocol, start / stop and status',
                       description='A web page on http://127.0.0.1:8080 (loopback unless --host'
                       ' says otherwise, then with a token in the URL); starts the'
                       ' acquisition on the synthetic camera when none runs.')
    console_main.add_arguments(p)
    p.set_defaults(func=console_main.run)
