"""``core/results.py``, the one writer of whole files: a writer that fails leaves the old file as
it was and no temporary file, npz bytes depend on the arrays only, JSON refuses NaN."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from prospective_repair.core import results


def test_failed_writer_leaves_old_file_intact(tmp_path):
    path = tmp_path / 'summary.json'
    results.write_json(path, {'old': 1})
    before = path.read_bytes()

    def half_then_crash(tmp):
        tmp.write_text('{"new": ', encoding='utf-8')  # half a file, then the writer dies
        raise RuntimeError('writer crashed')

    with pytest.raises(RuntimeError, match='writer crashed'):
        results.atomic_write(path, half_then_crash)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ['summary.json']  # no temporary left


def test_failed_writer_leaves_no_file_where_there_was_none(tmp_path):
    with pytest.raises(ValueError):
        results.write_json(tmp_path / 'bad.json', {'x': float('nan')})  # NaN is not JSON
    assert list(tmp_path.iterdir()) == []


def test_before_replace_runs_after_the_write_and_before_the_rename(tmp_path):
    """The checkpoint's rotation: the current file moves aside only once the new one is whole,
    and is not touched when the writer fails."""
    path = tmp_path / 'ck.bin'
    path.write_bytes(b'old')
    seen = []

    def rotate():
        seen.append(sorted(p.name for p in tmp_path.iterdir()))
        path.replace(tmp_path / 'ck.bin.prev')

    def fail(tmp):
        raise OSError('disk full')

    with pytest.raises(OSError):
        results.atomic_write(path, fail, before_replace=rotate)
    assert seen == [] and path.read_bytes() == b'old'
    results.atomic_write(path, lambda tmp: tmp.write_bytes(b'new'), durable=True,
                         before_replace=rotate)
    assert seen == [[results.temporary_path(path).name, 'ck.bin']]
    assert path.read_bytes() == b'new' and (tmp_path / 'ck.bin.prev').read_bytes() == b'old'


def test_temporary_path_keeps_the_suffix(tmp_path):
    """``np.savez`` adds ``.npz`` to a name without it; the temporary name already ends so."""
    path = tmp_path / 'policy.npz'
    results.atomic_write(path, lambda tmp: np.savez_compressed(tmp, a=np.arange(3)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ['policy.npz']
    with np.load(path) as data:
        np.testing.assert_array_equal(data['a'], np.arange(3))


def test_write_npz_same_arrays_same_bytes(tmp_path):
    arrays = {'reward': np.linspace(-1, 1, 50).reshape(2, 25), 'mask': np.arange(6) % 4 == 0}
    results.write_npz(tmp_path / 'a.npz', arrays)
    time.sleep(2.1)  # zip times have a two-second resolution
    results.write_npz(tmp_path / 'b.npz', dict(reversed(arrays.items())))
    assert (tmp_path / 'a.npz').read_bytes() == (tmp_path / 'b.npz').read_bytes()
    with np.load(tmp_path / 'a.npz') as data:
        assert sorted(data.files) == ['mask', 'reward']
        np.testing.assert_array_equal(data['reward'], arrays['reward'])


def test_write_json_text(tmp_path):
    results.write_json(tmp_path / 'x.json', {'a': [1, 2]})
    text = (tmp_path / 'x.json').read_text(encoding='utf-8')
    assert text.endswith('\n') and json.loads(text) == {'a': [1, 2]}
    results.write_json(tmp_path / 'inf.json', {'worst': float('inf')}, allow_nan=True)
    assert 'Infinity' in (tmp_path / 'inf.json').read_text(encoding='utf-8')
