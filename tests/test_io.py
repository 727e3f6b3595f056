"""anerf.io: atomic writes honour the umask, temporaries of killed writes are found, .npy errors name the file,
output paths are checked before work, printed JSON is strict."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from anerf.io import (UnreadableArray, UnwritableOutput, atomic_save_npy, atomic_write_json, check_writable_file,
                      check_writable_folder, dumps_strict, read_npy, remove_stale_temporaries,
                      temporary_target)


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_atomic_writes_get_the_mode_of_an_ordinary_open(tmp_path, umask):
    old = os.umask(umask)
    try:
        written = atomic_write_json(tmp_path / "sub" / "a.json", {"a": 1})
        with open(tmp_path / "plain", "w"):
            pass
    finally:
        os.umask(old)
    assert stat.S_IMODE(written.stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0o600
    assert stat.S_IMODE(written.stat().st_mode) == stat.S_IMODE((tmp_path / "plain").stat().st_mode)


def test_stale_temporaries_are_removed_and_nothing_else(tmp_path):
    (tmp_path / "a").mkdir()
    stale = [tmp_path / ".latest.pt.x1y2_9ab.tmp", tmp_path / "a" / ".r_000.png.abcdefgh.tmp"]
    # a temporary's name is mkstemp's: "." + target + "." + 8 characters + ".tmp"; a user's hidden file is not
    keep = [tmp_path / "notes.tmp", tmp_path / "a" / "r_000.png", tmp_path / ".hidden", tmp_path / ".chapter3.tex.tmp"]
    for p in stale + keep:
        p.write_bytes(b"x")
    removed = remove_stale_temporaries(tmp_path)
    assert sorted(removed) == sorted(stale)
    assert all(p.exists() for p in keep) and not any(p.exists() for p in stale)
    # a real temporary's name matches
    import tempfile
    fd, name = tempfile.mkstemp(prefix=".metrics.jsonl.", suffix=".tmp", dir=tmp_path)
    os.close(fd)
    assert temporary_target(name) == tmp_path / "metrics.jsonl"
    # only the targets accepted
    for p in stale:
        p.write_bytes(b"x")
    assert remove_stale_temporaries(tmp_path, targets=lambda t: t.name == "latest.pt") == [stale[0]]


def test_read_npy_names_the_file_and_the_problem(tmp_path):
    good = atomic_save_npy(tmp_path / "good.npy", np.arange(6.0).reshape(2, 3))
    assert read_npy(good).shape == (2, 3)
    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(os.urandom(300))
    pickled = tmp_path / "pickled.npy"
    np.save(pickled, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.npy"
    truncated.write_bytes(good.read_bytes()[:-8])
    for path, reason in ((garbage, "not a .npy file"), (pickled, "pickled Python objects"), (empty, "empty"),
                         (truncated, "not a readable .npy array")):
        with pytest.raises(UnreadableArray) as info:
            read_npy(path)
        assert str(path) in str(info.value) and reason in str(info.value), str(info.value)
    with pytest.raises(UnreadableArray, match="not a .npy file"):
        read_npy(garbage)
    assert "pickled" not in str(pytest.raises(UnreadableArray, read_npy, garbage).value)


def test_output_checks(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert check_writable_folder(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # nothing created
    with pytest.raises(UnwritableOutput, match="is a file, not a folder"):
        check_writable_folder(a_file)
    with pytest.raises(UnwritableOutput, match="is a file, not a folder"):
        check_writable_folder(a_file / "run")
    with pytest.raises(UnwritableOutput, match="is a folder, not a file"):
        check_writable_file(tmp_path)
    with pytest.raises(UnwritableOutput, match="--json"):
        check_writable_file(a_file / "report.json", what="--json")
    if os.geteuid() != 0:  # root writes into read-only folders
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            with pytest.raises(UnwritableOutput, match="not writable"):
                check_writable_folder(ro / "run")
        finally:
            ro.chmod(0o755)


def test_dumps_strict_never_writes_nan_or_infinity():
    text = dumps_strict({"a": float("nan"), "b": [1.5, float("inf"), -float("inf")], "c": np.float32(2.0)})
    assert json.loads(text) == {"a": None, "b": [1.5, None, None], "c": 2.0}
    assert "NaN" not in text and "Infinity" not in text
