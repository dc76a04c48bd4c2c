"""Reading the YAML files of mati_monitor (models, loop configs): PyYAML's safe loader only.

One reader for every file kind, so that a missing file, a syntax error (with its line) and an
unsafe tag read the same whatever the file is; the caller names the kind and the exception.

Two departures from plain ``yaml.safe_load``, both to spare surprises: numbers in exponent
form without a dot (``1e-3``) are floats, as in YAML 1.2 and JSON (YAML 1.1 reads them as
strings), and a key given twice in one mapping is an error (YAML says keys are unique;
PyYAML would keep the last silently).
"""

import re
from pathlib import Path
from typing import Any

import yaml

from mati_monitor.errors import MatiError

__all__ = ['read_yaml']


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with YAML 1.2 exponent floats and duplicate keys refused."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or \
                        key_node.tag == 'tag:yaml.org,2002:merge':
                    continue
                key = self.construct_object(key_node, deep=True)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'duplicate key {key!r}', key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


# The YAML 1.2 core schema's floats that YAML 1.1 lacks: an exponent without a dot.
_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float', re.compile(r'^[-+]?[0-9]+(?:\.[0-9]*)?[eE][-+]?[0-9]+$'),
    list('-+0123456789'))


def _one_line(text: Any) -> str:
    return ' '.join(str(text).split())


def read_yaml(path: str | Path, kind: str, error: type[MatiError]) -> Any:
    """Read and parse one YAML document with the safe loader (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The file.
    kind : str
        What the file is, for messages (``'model file'``, ``'loop config file'``).
    error : type
        The MatiError subclass to raise.

    Raises
    ------
    MatiError
        ``error`` with one line: not found, unreadable, ``YAML syntax error at line L, column
        C: ...``, ``duplicate key 'k' at line L ...``, or ``unsafe or unknown YAML tag at
        line L ...`` (the safe loader never builds Python objects; such tags are refused, not
        executed).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise error(f'{kind} not found: {path}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f'cannot read {kind} {path}: {_one_line(exc)}') from None
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = _one_line(exc.problem or exc.context or 'invalid YAML')
        if isinstance(exc, yaml.constructor.ConstructorError):
            if problem.startswith('duplicate key'):
                raise error(f'{path}: {problem}{line}') from None
            if 'tag' in problem:
                raise error(f'{path}: unsafe or unknown YAML tag{line}: {problem}') from None
        raise error(f'{path}: YAML syntax error{line}: {problem}') from None
    except yaml.YAMLError as exc:
        raise error(f'{path}: YAML error: {_one_line(exc)}') from None
