"""Reading the YAML files of mati_monitor (models, loop configs): ``safe_load`` only.

One reader for every file kind, so that a missing file, a syntax error (with its line) and an
unsafe tag read the same whatever the file is; the caller names the kind and the exception.
"""

from pathlib import Path
from typing import Any

import yaml

from mati_monitor.errors import MatiError

__all__ = ['read_yaml']


def _one_line(text: Any) -> str:
    return ' '.join(str(text).split())


def read_yaml(path: str | Path, kind: str, error: type[MatiError]) -> Any:
    """Read and parse one YAML document with ``yaml.safe_load``.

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
        C: ...``, or ``unsafe or unknown YAML tag at line L ...`` (``safe_load`` never builds
        Python objects; such tags are refused, not executed).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise error(f'{kind} not found: {path}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f'cannot read {kind} {path}: {_one_line(exc)}') from None
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = _one_line(exc.problem or exc.context or 'invalid YAML')
        if isinstance(exc, yaml.constructor.ConstructorError) and 'tag' in problem:
            raise error(f'{path}: unsafe or unknown YAML tag{line}: {problem}') from None
        raise error(f'{path}: YAML syntax error{line}: {problem}') from None
    except yaml.YAMLError as exc:
        raise error(f'{path}: YAML error: {_one_line(exc)}') from None
