"""``mati recover`` and the recorder on a full disk, and what happens to a recovered ``.part``
(issue 13, "Replay and recover rough edges").

A full disk is simulated by a file object whose writes fail with ENOSPC once a byte budget is
spent (the file itself is created, as on a real full disk), and, when the tests run as root
and may mount, by a real 64 kB tmpfs.
"""

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_mcap_io import _sample, _write

from mati_monitor.bag import EventRecorder, open_bag, recover
from mati_monitor.bag import _writer as writer_module
from mati_monitor.cli.main import main
from mati_monitor.errors import BagError


class _FullFile:
    """A binary file that takes ``budget`` bytes and then fails as a full disk does."""

    def __init__(self, path, mode, budget):
        self._file = open(path, mode)  # noqa: SIM115 - closed by close()
        self._budget = budget

    def write(self, data):
        if len(data) > self._budget:
            raise OSError(errno.ENOSPC, 'No space left on device')
        self._budget -= len(data)
        return self._file.write(data)

    def __getattr__(self, name):
        return getattr(self._file, name)


def _full_disk(monkeypatch, budget):
    """Every file BagWriter opens from now on holds at most ``budget`` bytes."""
    real_open = open

    def opener(path, mode='r', *args, **kwargs):
        if 'w' in mode and 'b' in mode:
            return _FullFile(path, mode, budget)
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(writer_module, 'open', opener, raising=False)


@pytest.mark.parametrize('budget', [0, 4, 3000])
def test_recover_on_a_full_disk_leaves_no_file(tmp_path, monkeypatch, capsys, budget):
    # 0 and 4 bytes: the header does not fit (BagWriter fails in its constructor, which left
    # a 0-byte .recovering.part behind); 3000: the disk fills in the middle.
    source = tmp_path / 'in' / 'run.mcap.part'
    source.parent.mkdir()
    whole = _write(tmp_path / 'in' / 'whole.mcap', _sample(200))
    source.write_bytes(whole.read_bytes()[:-200])  # no footer: what a SIGKILL leaves
    whole.unlink()
    out_dir = tmp_path / 'out'
    out_dir.mkdir()
    _full_disk(monkeypatch, budget)
    with pytest.raises(BagError, match='No space left on device') as error:
        recover(source, out_dir / 'run.mcap')
    assert '\n' not in str(error.value) and str(out_dir / 'run.mcap') in str(error.value)
    assert list(out_dir.iterdir()) == []
    # The command line: exit 2, one line, and the input left as it was (not renamed).
    code = main(['recover', str(source), '-o', str(out_dir / 'run.mcap')])
    _, err = capsys.readouterr()
    assert code == 2 and err.count('\n') == 1 and 'No space left on device' in err
    assert list(out_dir.iterdir()) == [] and source.is_file()


def _can_mount_tmpfs(where: Path) -> bool:
    if os.geteuid() != 0 or shutil.which('mount') is None:
        return False
    where.mkdir()
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=64k', 'tmpfs', str(where)],
                          capture_output=True)
    return done.returncode == 0


def test_recover_into_a_real_full_tmpfs(tmp_path):
    small = tmp_path / 'small'
    if not _can_mount_tmpfs(small):
        pytest.skip('needs root and mount -t tmpfs')
    try:
        source = tmp_path / 'big.mcap.part'
        whole = _write(tmp_path / 'whole.mcap', _sample(3000))
        assert whole.stat().st_size > 4 * 64 * 1024
        source.write_bytes(whole.read_bytes()[:-100])
        result = subprocess.run([sys.executable, '-m', 'mati_monitor.cli', 'recover',
                                 str(source), '-o', str(small / 'big.mcap')],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and result.stdout == ''
        assert result.stderr.count('\n') == 1 and 'No space left on device' in result.stderr
        assert sorted(p.name for p in small.iterdir()) == []
        assert source.is_file()
    finally:
        subprocess.run(['umount', str(small)], check=False)


def test_a_recovered_part_is_renamed_so_the_node_stops_listing_it(tmp_path, capsys):
    folder = tmp_path / 'logs' / 'arm'
    folder.mkdir(parents=True)
    part = folder / '20261213T213300.123Z_arm.mcap.part'
    whole = _write(tmp_path / 'whole.mcap', _sample(50))
    part.write_bytes(whole.read_bytes()[:-150])
    # The recorder lists it at start (the node warns about it) ...
    assert EventRecorder('arm', tmp_path / 'logs').stale_parts == (part,)
    code = main(['recover', str(part)])
    out, _ = capsys.readouterr()
    final = folder / '20261213T213300.123Z_arm.mcap'
    retired = part.with_name(part.name + '.recovered')
    assert code == 0 and out.startswith('recovered ')
    assert f'{part} renamed to {retired.name}' in out
    assert not part.exists() and retired.is_file() and final.is_file()
    with open_bag(final) as bag:
        assert sum(1 for _ in bag.messages()) > 0
    # ... and not after the recovery: nothing is left to warn about.
    assert EventRecorder('arm', tmp_path / 'logs').stale_parts == ()
    # --keep-part leaves the input as it is.
    again = folder / '20261213T213301.000Z_arm.mcap.part'
    again.write_bytes(retired.read_bytes())
    assert main(['recover', str(again), '--keep-part']) == 0
    assert again.is_file() and not again.with_name(again.name + '.recovered').exists()
    # An input not named .mcap.part is never renamed.
    plain = tmp_path / 'plain.mcap'
    plain.write_bytes(retired.read_bytes())
    assert main(['recover', str(plain)]) == 0
    assert plain.is_file()
    capsys.readouterr()


def test_the_recorder_names_the_file_when_the_disk_is_full(tmp_path, monkeypatch):
    recorder = EventRecorder('arm', tmp_path / 'logs', pre_trigger_ns=10**9,
                             post_trigger_ns=10**9)
    _full_disk(monkeypatch, 2000)
    messages = _sample(100)
    for number, (topic, kind, data, log_ns, pub_ns) in enumerate(messages):
        recorder.add(topic, kind, data, log_ns, pub_ns)
        if number == 10:
            recorder.trigger({'kind': 'interval'}, log_ns)
        recorder.poll(log_ns)
    assert recorder.error is not None and recorder.error.startswith('No space left on device (')
    assert str(tmp_path / 'logs' / 'arm') in recorder.error, recorder.error
    assert '.mcap.part' in recorder.error
    recorder.close()


def test_the_recorder_leaves_no_empty_part_when_not_even_a_header_fits(tmp_path, monkeypatch):
    recorder = EventRecorder('arm', tmp_path / 'logs')
    _full_disk(monkeypatch, 0)
    topic, kind, data, log_ns, pub_ns = _sample(1)[0]
    recorder.add(topic, kind, data, log_ns, pub_ns)
    recorder.trigger({'kind': 'interval'}, log_ns)
    assert recorder.error is not None and 'No space left on device' in recorder.error
    assert str(tmp_path / 'logs' / 'arm') in recorder.error
    assert list((tmp_path / 'logs' / 'arm').iterdir()) == []
    recorder.close()
    # The next start has nothing to warn about.
    assert EventRecorder('arm', tmp_path / 'logs').stale_parts == ()

