"""sb3_d3ql.common.files: atomic writes leave a file whole, and no temporary behind."""

from __future__ import annotations

import os
import stat

import pytest

from sb3_d3ql.common import files
from sb3_d3ql.common.files import FILE_MODE, atomic_write_bytes, atomic_write_text


def _names(directory):
    return sorted(p.name for p in directory.iterdir())


def test_writes_and_replaces(tmp_path):
    path = tmp_path / "sub" / "dir" / "out.bin"  # missing directories are created
    assert atomic_write_bytes(path, b"first")
    assert path.read_bytes() == b"first"
    assert atomic_write_bytes(str(path), b"second")
    assert path.read_bytes() == b"second"
    assert stat.S_IMODE(path.stat().st_mode) == FILE_MODE  # as open() would, not 0600
    assert _names(path.parent) == ["out.bin"]


def test_text_is_utf8_without_newline_translation(tmp_path):
    path = tmp_path / "t.csv"
    assert atomic_write_text(path, "a,é\r\nb\n")
    assert path.read_bytes() == "a,é\r\nb\n".encode()


def test_a_failed_rename_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "keep.npz"
    path.write_bytes(b"old content")

    def fail(*_args):
        raise OSError("simulated failure of the rename")

    monkeypatch.setattr(files.os, "replace", fail)
    with pytest.raises(OSError, match="simulated"):
        atomic_write_bytes(path, b"new content")
    assert path.read_bytes() == b"old content"
    assert _names(tmp_path) == ["keep.npz"]


def test_a_write_failing_midway_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "keep.csv"
    path.write_bytes(b"old content")
    real_fdopen = os.fdopen

    class HalfWriter:
        """Writes half the data to the temporary file, then fails (a full disk)."""

        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            self.f.flush()
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "fdopen", lambda fd, mode: HalfWriter(real_fdopen(fd, mode)))
    with pytest.raises(OSError, match="No space left"):
        atomic_write_bytes(path, b"new content, twice as long as the old one")
    assert path.read_bytes() == b"old content"
    assert _names(tmp_path) == ["keep.csv"]
    monkeypatch.undo()

    def interrupted(_fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(files.os, "fsync", interrupted)  # an interrupt is cleaned up as well
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(path, "new")
    assert path.read_bytes() == b"old content"
    assert _names(tmp_path) == ["keep.csv"]


def test_without_overwrite_the_first_write_wins(tmp_path):
    path = tmp_path / "record.json"
    assert atomic_write_text(path, "first", overwrite=False)
    assert not atomic_write_text(path, "second", overwrite=False)
    assert path.read_text() == "first"
    assert _names(tmp_path) == ["record.json"]


@pytest.mark.parametrize("algorithm", ["d3ql", "qlearning"])
def test_a_save_that_fails_midway_leaves_the_earlier_save_whole(tmp_path, monkeypatch, algorithm):
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    from sb3_d3ql import D3QL, QLearning

    if algorithm == "d3ql":
        model = D3QL("MlpPolicy", "CartPole-v1", learning_starts=0, buffer_size=500).learn(20)
    else:
        model = QLearning("TabularPolicy", "FrozenLake-v1").learn(20)
    model.save(tmp_path / "m")  # .zip added, as SB3 does
    before = (tmp_path / "m.zip").read_bytes()
    saves = [("save", BaseAlgorithm, "m", "m.zip")]
    if algorithm == "d3ql":
        model.save_replay_buffer(tmp_path / "rb")
        saves.append(("save_replay_buffer", OffPolicyAlgorithm, "rb", "rb.pkl"))
    kept = {name: (tmp_path / name).read_bytes() for *_, name in saves}
    assert kept["m.zip"] == before

    def crash(self, path, *args, **kwargs):
        path.write(b"half a file")  # what SB3 had written when the disk filled up
        raise OSError("No space left on device")

    for method, owner, given, name in saves:
        monkeypatch.setattr(owner, method, crash)
        with pytest.raises(OSError, match="No space left"):
            getattr(model, method)(tmp_path / given)
        assert (tmp_path / name).read_bytes() == kept[name]
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept)  # no temporary left


@pytest.mark.parametrize("cut", [0.1, 0.5, 0.9])
def test_loading_a_truncated_model_names_the_file(tmp_path, cut):
    from sb3_d3ql import D3QL, QLearning

    D3QL("MlpPolicy", "CartPole-v1", learning_starts=0).save(tmp_path / "d")
    QLearning("TabularPolicy", "FrozenLake-v1").save(tmp_path / "q")
    for cls, name in ((D3QL, "d.zip"), (QLearning, "q.zip")):
        whole = (tmp_path / name).read_bytes()
        (tmp_path / name).write_bytes(whole[: int(len(whole) * cut)])
        with pytest.raises(
            ValueError, match=rf"{cls.__name__}.load: .*{name} is not a readable SB3 model file"
        ):
            cls.load(tmp_path / name)
