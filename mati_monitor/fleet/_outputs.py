"""Outputs of ``mati fleet``: the table, ``--json`` and ``--junit``.

Every file is written under a temporary name beside the target (``.<name>.part``) and renamed
when complete, so that an interrupted run (SIGINT, SIGTERM) leaves the previous file or none,
never a partial one.
"""

import json
import os
import socket
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO

from mati_monitor import files
from mati_monitor.errors import ConfigError
from mati_monitor.fleet._collect import FleetCollector, FleetTotals, LoopRow
from mati_monitor.units import NS_PER_S, format_ns_down

__all__ = ['format_table', 'write_atomic', 'check_output_path', 'write_json', 'write_junit',
           'JUNIT_VIOLATIONS']

#: Violations listed in the text of a JUnit ``<failure>`` (all of them are in ``--json``).
JUNIT_VIOLATIONS = 50

_COLUMNS = ('bag', 'loop', 'transmissions', 'max interval / MATI', 'violations',
            'persistence errors', 'order errors', 'max delay [s]', 'error')


def _cell(value, spec: str = '') -> str:
    return '-' if value is None else format(value, spec)


def format_table(rows: Sequence[LoopRow], totals: FleetTotals) -> str:
    """Return the fleet table (rows as given: sort them worst first) and a verdict line.

    ``persistence errors`` and ``max delay`` are shown when the replay JSON of the loop has
    the keys ``persistence_errors`` and ``max_delay_s``, ``-`` otherwise.
    """
    table = [_COLUMNS]
    for row in rows:
        if row.error is not None:
            table.append((row.bag, '-', '-', '-', '-', '-', '-', '-', row.error))
            continue
        ratio = '-' if row.ratio is None else f'{row.ratio:.3f}'
        table.append((row.bag, row.loop or '-', str(row.transmissions), ratio,
                      str(row.violations), _cell(row.persistence_errors),
                      _cell(row.order_errors), _cell(row.max_delay_s, '.6g'), '-'))
    widths = [max(len(line[col]) for line in table) for col in range(len(_COLUMNS))]
    numeric = {2, 3, 4, 5, 6, 7}
    lines = ['  '.join(cell.rjust(width) if col in numeric else cell.ljust(width)
                       for col, (cell, width) in enumerate(zip(line, widths, strict=True))
                       ).rstrip() for line in table]
    lines.append('')
    checked = f'{totals.checked} of {totals.bags} bag(s) checked'
    if totals.errors:
        checked += f', {totals.errors} could not be checked'
    others = totals.bags_not_ok - totals.bags_with_violations
    broken = (f'; {others} bag(s) NOT OK without a violation (a broken assumption or an '
              'unconfirmed live record, as mati replay says)') if others else ''
    if totals.violations:
        lines.append(f'verdict: {totals.violations} violation(s) of the MATI in '
                     f'{totals.bags_with_violations} bag(s){broken}; {checked}')
    else:
        lines.append(f'verdict: no violation of the MATI{broken}; {checked}')
    return '\n'.join(lines)


def check_output_path(path: Path, flag: str, directory: bool = False) -> None:
    """Refuse, before the work, an output whose place cannot be written."""
    target = Path(path)
    if directory:
        if target.exists() and not target.is_dir():
            raise ConfigError(f'{flag} {target}: exists and is not a directory')
        parent = target if target.exists() else target.parent
    else:
        if target.is_dir():
            raise ConfigError(f'{flag} {target}: is a directory')
        parent = target.parent
    parent = parent if str(parent) else Path('.')
    while not parent.exists():
        parent = parent.parent  # created when written
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f'{flag} {target}: cannot write in {parent}')


def write_atomic(path: Path, write: Callable[[IO], None], flag: str, binary: bool = False
                 ) -> Path:
    """Call ``write(stream)`` on ``.<name>.part`` beside ``path``, then rename it to ``path``.

    On any exception (KeyboardInterrupt and the SystemExit of SIGTERM included) the
    temporary file is removed and the exception goes on; an OSError becomes a ConfigError.
    """
    target = Path(path)
    try:
        return files.write_atomic(target, write, binary)
    except OSError as exc:
        raise ConfigError(f'{flag} {target}: cannot write: {exc.strerror or exc}') from None


def write_json(path: Path, collector: FleetCollector, totals: FleetTotals,
               extra: dict | None = None) -> Path:
    """Write ``{"bags": [...], "totals": {...}}``, bag by bag from the collector's spool.

    Each bag is ``{"bag": PATH, "error": null or one line, "loops": [...]}`` (each loop as
    in ``mati replay --json``) plus ``files``, ``warnings`` and ``seconds``.
    """
    def write(stream: IO) -> None:
        stream.write('{"bags": [')
        for number, doc in enumerate(collector.documents()):
            stream.write(',\n ' if number else '\n ')
            json.dump(doc, stream, allow_nan=False)
        document_tail = {'totals': totals.as_dict(), **(extra or {})}
        stream.write('\n],\n')
        stream.write(json.dumps(document_tail, allow_nan=False, indent=1)[1:].lstrip('\n'))
        stream.write('\n')

    return write_atomic(path, write, '--json')


def _failure_text(loop: dict) -> tuple[str, str]:
    violations = loop['violations']
    mati_ns = loop['mati_ns']
    worst = max(violations, key=lambda item: item['interval_ns'])
    message = (f'{len(violations)} violation(s) of the MATI {format_ns_down(mati_ns, 6)} s; '
               'longest '
               f'interval {worst["interval_ns"] / NS_PER_S:.9g} s = '
               f'{worst["interval_ns"] / mati_ns:.3f} x MATI')
    lines = [f'stamp {item["stamp_ns"] / NS_PER_S:.9f} s: interval '
             f'{item["interval_ns"] / NS_PER_S:.9f} s ({item["interval_ns"] / mati_ns:.3f} x '
             f'MATI) on {item["topic"]} after {item["prev_topic"]}'
             for item in violations[:JUNIT_VIOLATIONS]]
    if len(violations) > JUNIT_VIOLATIONS:
        lines.append(f'... and {len(violations) - JUNIT_VIOLATIONS} more (all in --json)')
    return message, '\n'.join(lines)


def _suite(number: int, doc: dict, timestamp: str, hostname: str) -> ET.Element:
    suite = ET.Element('testsuite')
    properties = ET.SubElement(suite, 'properties')
    for file in doc['files']:
        ET.SubElement(properties, 'property', name='file', value=file)
    seconds = float(doc['seconds'])
    failures = errors = 0
    if doc['error'] is not None:
        case = ET.SubElement(suite, 'testcase', name='read bag', classname=doc['bag'],
                             time=f'{seconds:.3f}')
        ET.SubElement(case, 'error', message=doc['error'], type='BagError').text = doc['error']
        errors = 1
    summary = doc.get('verdict') or {}
    if summary.get('exit_code') and not any(loop['violations'] for loop in doc['loops']):
        # NOT OK without a violation (mati replay exits 1): a broken assumption or an
        # unconfirmed live record; one testcase carries replay's verdict line.
        case = ET.SubElement(suite, 'testcase', name='replay verdict', classname=doc['bag'],
                             time='0.000')
        ET.SubElement(case, 'failure', message=summary.get('line', 'NOT OK'),
                      type='NotOk').text = summary.get('line', 'NOT OK')
        failures += 1
    for loop in doc['loops']:
        case = ET.SubElement(suite, 'testcase', name=f'loop {loop["name"]}',
                             classname=doc['bag'],
                             time=f'{seconds / max(1, len(doc["loops"])):.3f}')
        if loop['violations']:
            message, text = _failure_text(loop)
            ET.SubElement(case, 'failure', message=message, type='MatiViolation').text = text
            failures += 1
    ET.SubElement(suite, 'system-out').text = ''
    ET.SubElement(suite, 'system-err').text = '\n'.join(doc['warnings'])
    tests = len(suite.findall('testcase'))
    suite.attrib.update(name=doc['bag'], tests=str(tests), failures=str(failures),
                        errors=str(errors), skipped='0', time=f'{seconds:.3f}',
                        timestamp=timestamp, hostname=hostname, id=str(number),
                        package='mati_fleet')
    # ElementTree keeps insertion order: name first reads best in CI logs.
    suite.attrib = dict(sorted(suite.attrib.items(), key=lambda item: item[0] != 'name'))
    return suite


def write_junit(path: Path, collector: FleetCollector, totals: FleetTotals,
                timestamp: str) -> Path:
    """Write the JUnit XML: one ``<testsuite>`` per bag, one ``<testcase>`` per loop.

    A loop with a violation has a ``<failure type="MatiViolation">``; a bag that could not be
    checked is one testcase ``read bag`` with an ``<error type="BagError">``. The layout is
    Ant's (``testsuites/testsuite/testcase`` with ``name``, ``classname``, ``tests``,
    ``failures``, ``errors``, ``time``), which Jenkins, GitLab, GitHub and Azure read.
    """
    hostname = socket.gethostname() or 'localhost'

    # The root's counts from the rows, so that the suites can be streamed after it.
    extra = totals.bags_not_ok - totals.bags_with_violations   # 'replay verdict' testcases
    tests = len(collector.rows) + extra
    failures = sum(1 for row in collector.rows if row.violations) + extra
    errors = sum(1 for row in collector.rows if row.error is not None)

    def write(stream: IO) -> None:
        stream.write('<?xml version="1.0" encoding="UTF-8"?>\n')
        root = ET.Element('testsuites', name='mati fleet', tests=str(tests),
                          failures=str(failures), errors=str(errors),
                          time=f'{totals.seconds:.3f}')
        stream.write(ET.tostring(root, encoding='unicode').replace(' />', '>') + '\n')
        for number, doc in enumerate(collector.documents()):
            suite = _suite(number, doc, timestamp, hostname)
            ET.indent(suite, space=' ', level=1)
            stream.write(' ' + ET.tostring(suite, encoding='unicode').rstrip() + '\n')
        stream.write('</testsuites>\n')

    return write_atomic(path, write, '--junit')
