"""gtrac_id.outputs, as a hostile user meets it (issue 18, sections 1, 2, 3 and 5).

Every output is written to an exclusive temporary file beside the target and renamed
onto it: a symbolic link planted at the temporary name or at the target is never written
through, an error, a full disk or an interrupt leaves the previous file as it was and no
temporary file behind, two processes writing one target end with one complete file, and
an output that is one of the command's inputs (also through a link) is refused.
"""

from __future__ import annotations

import errno
import multiprocessing
import os
import stat
import sys
from pathlib import Path

import pytest

from gtrac_id import outputs
from gtrac_id.errors import UsageError
from gtrac_id.outputs import (
    TEMP_SUFFIX,
    AtomicOutput,
    atomic_output,
    check_not_input,
    commit_together,
    make_folder,
    os_error_line,
    protect_inputs,
    replace_atomically,
)

VICTIM = b"the victim's own precious bytes\n"


def temps(folder: Path) -> list[str]:
    """The temporary files left in a folder (any name ending in the suffix)."""
    return sorted(p.name for p in Path(folder).iterdir() if p.name.endswith(TEMP_SUFFIX))


@pytest.fixture(autouse=True)
def _no_interrupt_left():
    outputs.clear_interrupt()
    yield
    outputs.clear_interrupt()


@pytest.fixture
def victim(tmp_path) -> Path:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    v = elsewhere / "victim.txt"
    v.write_bytes(VICTIM)
    return v


# --- whole or not at all -------------------------------------------------------------------


def test_commit_writes_the_whole_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "a.json"
    replace_atomically(target, "{}\n")
    assert target.read_text() == "{}\n"
    assert temps(tmp_path) == []


def test_temporary_is_a_dot_name_beside_the_target_until_commit(tmp_path):
    target = tmp_path / "out.parquet"
    out = AtomicOutput(target)
    try:
        assert out.tmp.parent == tmp_path
        assert out.tmp.name.startswith(".out.parquet.") and out.tmp.name.endswith(TEMP_SUFFIX)
        assert not target.exists()
        f = out.open("w")
        f.write("x")
    finally:
        out.commit()
    assert target.read_text() == "x"
    assert temps(tmp_path) == []


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_an_error_or_interrupt_in_the_block_leaves_the_previous_file(tmp_path, error):
    target = tmp_path / "m.json"
    target.write_text("good\n")
    with pytest.raises(type(error)):
        with atomic_output(target, "w") as f:
            f.write("half a docu")
            f.flush()
            raise error
    assert target.read_text() == "good\n"
    assert temps(tmp_path) == []


def test_an_error_with_no_previous_file_leaves_nothing(tmp_path):
    target = tmp_path / "new.json"
    with pytest.raises(RuntimeError):
        with atomic_output(target, "w") as f:
            f.write("x")
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []


def test_a_noted_interrupt_commits_nothing(tmp_path):
    """A Ctrl-C that Python swallowed (noted by the CLI's handler) still stops the commit."""
    target = tmp_path / "m.json"
    target.write_text("good\n")
    out = AtomicOutput(target)
    out.open("w").write("new\n")
    outputs.note_interrupt()
    assert outputs.interrupted()
    with pytest.raises(KeyboardInterrupt):
        out.commit()
    assert target.read_text() == "good\n"
    assert temps(tmp_path) == []


def test_abandoned_output_removes_its_temporary(tmp_path):
    out = AtomicOutput(tmp_path / "x")
    tmp = out.tmp
    assert tmp.exists()
    del out
    import gc

    gc.collect()
    assert not tmp.exists()


def test_new_file_has_the_mode_of_an_ordinary_new_file(tmp_path):
    old = os.umask(0o022)
    try:
        replace_atomically(tmp_path / "a", b"x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "a").st_mode) == 0o644


def test_long_names_still_get_a_temporary_name(tmp_path):
    target = tmp_path / ("n" * 250)
    replace_atomically(target, b"x")
    assert target.read_bytes() == b"x"


# --- full disk and other OS errors ---------------------------------------------------------


def test_enospc_at_write_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "m.json"
    target.write_text('{"good": true}\n')

    def full(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "write", full)
    with pytest.raises(OSError) as info:
        replace_atomically(target, '{"new": 1}\n')
    monkeypatch.undo()
    assert info.value.errno == errno.ENOSPC
    assert os_error_line(info.value) == f"{target}: No space left on device"
    assert target.read_text() == '{"good": true}\n'
    assert temps(tmp_path) == []


def test_enospc_at_flush_keeps_the_previous_file(tmp_path, monkeypatch):
    """A buffered file object's data reaches the disk at the commit's flush."""
    target = tmp_path / "m.json"
    target.write_text("good\n")
    real = os.fsync

    def failing(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "fsync", failing)
    with pytest.raises(OSError) as info:
        with atomic_output(target, "w") as f:
            f.write("new\n")
    monkeypatch.setattr(outputs.os, "fsync", real)
    assert info.value.filename == str(target)
    assert target.read_text() == "good\n"
    assert temps(tmp_path) == []


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_dev_full_is_written_directly_and_fails_with_enospc():
    with pytest.raises(OSError) as info:
        replace_atomically("/dev/full", b"x" * 100_000)
    assert os_error_line(info.value) == "/dev/full: No space left on device"


def test_dev_null_is_written_directly():
    assert replace_atomically("/dev/null", b"x") == Path("/dev/null")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_folder_under_a_file_names_the_file(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "a.txt").write_text("a file\n")
    with pytest.raises(NotADirectoryError) as info:
        replace_atomically(tmp_path / "out" / "a.txt" / "b" / "m.json", "x")
    assert os_error_line(info.value) == f"{tmp_path / 'out' / 'a.txt'}: Not a directory"
    with pytest.raises(NotADirectoryError):
        make_folder(tmp_path / "out" / "a.txt")


def test_a_folder_as_target_is_an_error_before_writing(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(IsADirectoryError):
        AtomicOutput(tmp_path / "d")
    assert temps(tmp_path) == []


def test_unwritable_folder_names_the_target(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into any folder")
    ro = tmp_path / "ro"
    ro.mkdir(0o500)
    with pytest.raises(PermissionError) as info:
        replace_atomically(ro / "m.json", "x")
    assert info.value.filename == str(ro / "m.json")


def test_os_error_line_forms():
    assert os_error_line(OSError(errno.ENOENT, "No such file or directory", "a/b")) == "a/b: No such file or directory"
    assert os_error_line(OSError(errno.EEXIST, "File exists", "a", None, "b")) == "a -> b: File exists"
    assert os_error_line(OSError("Error writing bytes to file. Detail: [errno 28] No space left on device")) == \
        "No space left on device"
    assert os_error_line(OSError()) == "OSError"
    assert "\n" not in os_error_line(OSError("two\nlines"))


def test_commit_together_all_or_none(tmp_path, monkeypatch):
    a, b = tmp_path / "r.html", tmp_path / "r.pdf"
    a.write_text("old html")
    b.write_text("old pdf")
    oa, ob = AtomicOutput(a), AtomicOutput(b)
    oa.open("w").write("new html")
    ob.open("w").write("new pdf")
    calls = []
    real = os.fsync

    def second_fails(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        real(fd)

    monkeypatch.setattr(outputs.os, "fsync", second_fails)
    with pytest.raises(OSError):
        commit_together(oa, ob)
    monkeypatch.undo()
    assert (a.read_text(), b.read_text()) == ("old html", "old pdf")
    assert temps(tmp_path) == []


# --- links ----------------------------------------------------------------------------------


def test_planted_link_at_the_temporary_name_is_never_written_through(tmp_path, victim, monkeypatch):
    """The attacker guessed the name: creation fails on it (O_EXCL|O_NOFOLLOW), another is drawn."""
    target = tmp_path / "out.parquet"
    real = outputs._temporary_name
    planted = []

    def predicted(name):
        tmp = real(name)
        if not planted:
            os.symlink(victim, tmp_path / tmp)
            planted.append(tmp)
        return tmp

    monkeypatch.setattr(outputs, "_temporary_name", predicted)
    replace_atomically(target, b"parquet bytes")
    assert target.read_bytes() == b"parquet bytes"
    assert victim.read_bytes() == VICTIM
    assert os.path.islink(tmp_path / planted[0])  # the attacker's link, untouched


def test_planted_dangling_link_at_the_temporary_name_creates_nothing(tmp_path, monkeypatch):
    target = tmp_path / "out.csv"
    real = outputs._temporary_name
    aim = tmp_path / "created_by_the_link"
    planted = []

    def predicted(name):
        tmp = real(name)
        if not planted:
            os.symlink(aim, tmp_path / tmp)
            planted.append(tmp)
        return tmp

    monkeypatch.setattr(outputs, "_temporary_name", predicted)
    replace_atomically(target, b"x")
    assert not aim.exists()


@pytest.mark.parametrize("name", ["out.parquet.partial", ".out.parquet.partial", "out.parquet.tmp",
                                  ".out.parquet.tmp", "out.parquet~"])
def test_links_at_the_old_fixed_names_are_left_alone(tmp_path, victim, name):
    os.symlink(victim, tmp_path / name)
    replace_atomically(tmp_path / "out.parquet", b"new")
    assert victim.read_bytes() == VICTIM
    assert (tmp_path / "out.parquet").read_bytes() == b"new"


def test_link_at_the_target_is_replaced_not_followed(tmp_path, victim):
    target = tmp_path / "a.parquet"
    os.symlink(victim, target)
    replace_atomically(target, b"new")
    assert victim.read_bytes() == VICTIM
    assert not target.is_symlink() and target.read_bytes() == b"new"


def test_link_at_the_folder_of_a_temporary_is_the_folder(tmp_path):
    """The target's folder may be a link the user made: the file lands in the linked folder."""
    real = tmp_path / "real"
    real.mkdir()
    os.symlink(real, tmp_path / "via")
    replace_atomically(tmp_path / "via" / "a", b"x")
    assert (real / "a").read_bytes() == b"x"
    assert temps(real) == []


# --- inputs ---------------------------------------------------------------------------------


def test_an_input_is_never_written_over(tmp_path):
    log = tmp_path / "x.csv"
    log.write_bytes(b"input")
    os.symlink(log, tmp_path / "link.csv")
    os.link(log, tmp_path / "hard.csv")
    for out in (log, tmp_path / "link.csv", tmp_path / "hard.csv", tmp_path / "." / "x.csv"):
        with pytest.raises(UsageError) as info:
            replace_atomically(out, b"output", inputs=[log])
        assert "is an input of this command" in str(info.value)
        assert "\n" not in str(info.value)
    assert log.read_bytes() == b"input"
    assert temps(tmp_path) == []


def test_an_input_given_through_a_link_is_protected(tmp_path):
    log = tmp_path / "x.csv"
    log.write_bytes(b"input")
    os.symlink(log, tmp_path / "link.csv")
    with pytest.raises(UsageError):
        check_not_input(log, [tmp_path / "link.csv"])


def test_protect_inputs_registers_for_the_block(tmp_path):
    log = tmp_path / "p.json"
    log.write_bytes(b"input")
    with protect_inputs([log, None, tmp_path / "missing"]):
        with pytest.raises(UsageError):
            replace_atomically(log, b"output")
    assert log.read_bytes() == b"input"
    replace_atomically(log, b"output")  # outside the block: an ordinary file
    assert log.read_bytes() == b"output"


def test_a_new_file_and_an_other_file_are_no_input(tmp_path):
    log = tmp_path / "x.csv"
    log.write_bytes(b"input")
    check_not_input(tmp_path / "new.csv", [log])
    (tmp_path / "other.csv").write_bytes(b"input")  # same content, another file
    check_not_input(tmp_path / "other.csv", [log])


# --- two runs at once -------------------------------------------------------------------------


def _writer(path: str, byte: int, barrier) -> None:
    barrier.wait()
    for _ in range(20):
        with AtomicOutput(path) as out:
            f = out.open("wb")
            for _ in range(64):
                f.write(bytes([byte]) * 4096)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork")
def test_two_processes_on_one_target_end_with_one_complete_file(tmp_path):
    target = tmp_path / "same.bin"
    ctx = multiprocessing.get_context("fork")
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_writer, args=(str(target), b, barrier)) for b in (ord("a"), ord("b"))]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0]
    data = target.read_bytes()
    assert len(data) == 64 * 4096
    assert data in (b"a" * len(data), b"b" * len(data))
    assert temps(tmp_path) == []


# --- interrupts at the worst moment ----------------------------------------------------------------


@pytest.mark.skipif(not hasattr(__import__("signal"), "pthread_sigmask"), reason="POSIX")
def test_ctrl_c_right_after_the_temporary_is_created_leaves_nothing(tmp_path, monkeypatch):
    """SIGINT delivered the instant the temporary file exists (where a test polling for
    it sends it): the file is removed, never left beside the target."""
    import signal

    real_open = os.open

    def open_then_interrupt(path, flags, mode=0o777, **kw):
        fd = real_open(path, flags, mode, **kw)
        if str(path).endswith(TEMP_SUFFIX):
            signal.raise_signal(signal.SIGINT)
        return fd

    monkeypatch.setattr(outputs.os, "open", open_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        AtomicOutput(tmp_path / "a.csv")
    monkeypatch.undo()
    assert temps(tmp_path) == []
    assert list(tmp_path.iterdir()) == []
