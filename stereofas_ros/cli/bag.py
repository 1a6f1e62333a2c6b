"""``stereofas bag info|repair BAG``: inspect a recorded bag; make it readable after a crash."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from typing import Any

from stereofas_ros.bag import repair_bag, verify_bag
from stereofas_ros.contract import SESSION_KEY
from stereofas_ros.session import bag_session_info, complete_session_yaml


def add_parser(sub) -> None:
    p = sub.add_parser('bag', help='inspect (info) or repair a recorded bag')
    bag_sub = p.add_subparsers(dest='bag_command', required=True, metavar='{info,repair}')
    info = bag_sub.add_parser('info', help='topics, types, counts, rates, duration, session'
                              ' metadata')
    info.add_argument('bag', help='rosbag2 folder, .mcap or .db3 file')
    info.add_argument('--json', action='store_true', help='machine-readable output')
    info.add_argument('--verify', action='store_true',
                      help='also read every chunk and check its CRC and the summary CRC'
                      ' (exit 1 when something fails)')
    info.set_defaults(func=run_info)
    rep = bag_sub.add_parser('repair', help='after a crash, rebuild the MCAP index/summary and'
                             ' metadata.yaml from what was written (the original is kept),'
                             ' drop chunks that fail their CRC, and complete session.yaml')
    rep.add_argument('bag', help='rosbag2 folder, .mcap or .db3 file')
    rep.add_argument('--json', action='store_true', help='machine-readable output')
    rep.set_defaults(func=run_repair)


def _utc(ns: int | None) -> str:
    if ns is None:
        return '-'
    t = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
    return t.strftime('%Y-%m-%d %H:%M:%S.%f')[:-3] + ' UTC'


def _size(size: int) -> str:
    n = float(size)
    for unit in ('B', 'kB', 'MB', 'GB'):
        if n < 1000 or unit == 'GB':
            return f'{n:.0f} {unit}' if unit == 'B' else f'{n:.1f} {unit}'
        n /= 1000
    return f'{n} B'  # pragma: no cover


def format_info(info: dict[str, Any]) -> str:
    files = info['files']
    lines = [
        f'bag:        {info["path"]}',
        f'storage:    {info["storage"]}, {len(files)} file(s),'
        f' {_size(sum(f["bytes"] for f in files))}',
        f'start:      {_utc(info["start_ns"])}',
        f'end:        {_utc(info["end_ns"])}',
        f'duration:   {info["duration_s"]:.3f} s',
        f'messages:   {info["message_count"]}',
        '',
    ]
    width = max([len('topic')] + [len(t) for t in info['topics']])
    twidth = max([len('type')] + [len(t['type']) for t in info['topics'].values()])
    lines.append(f'{"topic":<{width}}  {"type":<{twidth}}  {"count":>7}  {"rate (Hz)":>9}'
                 f'  {"dropped":>7}')
    for name, t in info['topics'].items():
        rate = '-' if t['rate_hz'] is None else f'{t["rate_hz"]:.1f}'
        dropped = '-' if t['dropped'] is None else str(t['dropped'])
        latched = '  (latched)' if t['latched'] else ''
        lines.append(f'{name:<{width}}  {t["type"]:<{twidth}}  {t["count"]:>7}  {rate:>9}'
                     f'  {dropped:>7}{latched}')
    session = info.get('session')
    lines.append('')
    if session:
        lines.append('session:')
        for key, value in session.items():
            text = str(value).replace('\n', ' / ')
            lines.append(f'  {key}: {text}')
        for key in ('session_started', 'session_stopped'):
            if key in info:
                lines.append(f'  {key.split("_", 1)[1]}: {info[key]}')
    else:
        lines.append('session:    (no session metadata)')
    if info.get('session_yaml'):
        lines.append(f'session.yaml: {info["session_yaml"]}')
    if info.get('session_problem'):
        lines.append(f'warning: {info["session_problem"]}')
    other = {k: v for k, v in info['custom_data'].items() if k != SESSION_KEY}
    if other:
        lines.append('custom data:')
        lines += [f'  {k}: {v}' for k, v in sorted(other.items())]
    return '\n'.join(lines)


def format_verification(checks: list[dict[str, Any]]) -> str:
    lines = ['', 'verify:']
    for v in checks:
        crcs = ('no CRCs (written before they were)' if v['chunks_without_crc'] == v['chunks']
                and v['chunks'] else f'{v["chunks"] - v["chunks_bad"]} of {v["chunks"]} pass')
        lines.append(f'  {v["path"]}: {v["messages"]} messages checked; chunk CRCs: {crcs};'
                     f' summary CRC: {v["summary_crc"]}')
        lines += [f'  problem: {p}' for p in v['problems']]
    ok = not any(v['problems'] for v in checks)
    lines.append('  OK' if ok else '  FAILED: the chunks named above are skipped on reading')
    return '\n'.join(lines)


def run_info(args) -> int:
    info = bag_session_info(args.bag)
    if args.verify:
        info['verify'] = [v.as_dict() for v in verify_bag(args.bag)]
    if args.json:
        print(json.dumps(info, indent=2, default=str))
    else:
        print(format_info(info) + (format_verification(info['verify']) if args.verify
                                   else ''))
    return 1 if args.verify and any(v['problems'] for v in info['verify']) else 0


def run_repair(args) -> int:
    report = repair_bag(args.bag)
    session_yaml = complete_session_yaml(report.path)
    if args.json:
        print(json.dumps({
            'path': str(report.path), 'action': report.action, 'storage': report.storage,
            'message_count': report.message_count, 'topics': report.topics,
            'start_ns': report.start_ns, 'end_ns': report.end_ns,
            'rebuilt': [str(p) for p in report.rebuilt],
            'backups': [str(p) for p in report.backups], 'notes': list(report.notes),
            'session_yaml_completed': str(session_yaml) if session_yaml else None,
        }, indent=2))
    else:
        print(report.summary())
        if session_yaml is not None:
            print(f'{session_yaml}: completed (stopped, topics) from the repaired bag')
    return 0
