"""What a shared-memory reader checks before it reads (no ROS): references and segments that no
writer of this host made are refused as `BadRef` (never followed, never blocked on, never read
past the mapping), and the genuine reference next to them still reads; a slot's array table
is checked against its payload."""
from __future__ import annotations

import os
import struct
import threading

import numpy as np
import pytest

from mix3d_core import contract
from mix3d_ros.shm_link import _parse_slot, _serialize_into
from mix3d_ros.shm_ring import SHM_DIR, Ref, ShmError, ShmReader, ShmWriter
from mix3d_ros.shm_validate import MAGIC, SEG_FORMAT, VERSION, BadRef, check_name


@pytest.fixture()
def ring():
    writer, reader = ShmWriter("test_validate", slots=4, min_capacity=4096), ShmReader()
    yield writer, reader
    reader.close()
    writer.close()


def _fill(view: memoryview) -> None:
    view[:] = bytes(range(len(view)))


@pytest.fixture()
def planted():
    """Files planted in /dev/shm under a ring's name (this process's pid): removed afterwards."""
    paths = []

    def plant(tag: str):
        path = SHM_DIR / f"mix3d_{os.getpid()}_{tag}_0"
        paths.append(path)
        return path

    yield plant
    for path in paths:
        if path.is_dir() and not path.is_symlink():
            path.rmdir()
        else:
            path.unlink(missing_ok=True)


FORGED = {   # what a forger changes in a genuine reference to slot 0 of a 4-slot, 4096-byte ring
    "offset past the mapping": {"offset": 4611686018427387848},
    "offset before the slot header": {"offset": 0},
    "offset inside the payload": {"offset": 64 + 64 + 8},
    "offset of another slot": {"offset": 64 + (64 + 4096) + 64},
    "slot out of range": {"slot": 4},
    "size past the slot": {"size": 4097},
    "huge size": {"size": 1 << 62},
    "another publisher's pid": {"pid": 1},
    "no pid at all": {"pid": 0},
    "pid past any pid": {"pid": 4294967295},
}


@pytest.mark.parametrize("how", ["read", "view"])
@pytest.mark.parametrize("forgery", sorted(FORGED))
def test_numbers_outside_the_ring_are_refused_before_any_read(ring, forgery, how):
    writer, reader = ring
    ref = writer.write(100, _fill)
    assert ref.slot == 0
    forged = Ref(**{**ref.__dict__, **FORGED[forgery]})
    with pytest.raises(BadRef):
        getattr(reader, how)(forged)
    assert not reader.pins.segments()                   # refused before any pin
    got = reader.read(ref) if how == "read" else reader.view(ref).array
    np.testing.assert_array_equal(got, np.arange(100, dtype=np.uint8))


@pytest.mark.parametrize("name", ["../../tmp/x/fifo", "mix3d_1_a/../../etc_0", "mix3d_1_.._0", "/dev/shm/mix3d_1_a_0",
                                  "psm_1234", "sem.mix3d_1_a_0", "mix3d_1_a_0\x00", "mix3d_1_", "", "mix3d_1_" + "a" * 300 + "_0"])
def test_names_a_writer_never_makes_are_refused_unopened(name):
    with pytest.raises(BadRef, match="not a mix3d ring"):
        check_name(name, 1)
    with pytest.raises(BadRef):
        ShmReader().read(Ref(name, 0, 128, 8, 0, 2, 1))


def _read_in_thread(reader: ShmReader, ref: Ref, path) -> BaseException | None:
    """The reader's answer to ``ref``, from a thread that must finish within 5 s (a FIFO opened
    blocking would hold it forever: then the FIFO's other end is opened to let it go)."""
    out: list[BaseException | None] = []

    def run():
        try:
            reader.read(ref)
            out.append(None)
        except BaseException as exc:  # noqa: BLE001 - the answer under test
            out.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(5)
    if t.is_alive():
        os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        t.join(5)
        pytest.fail(f"reading {ref.segment} blocked")
    return out[0]


def test_a_fifo_is_refused_without_blocking(tmp_path, planted):
    reader = ShmReader()
    outside = tmp_path / "fifo"
    os.mkfifo(outside)
    rel = os.path.relpath(outside, SHM_DIR)          # the probe's ../../tmp/.../fifo
    exc = _read_in_thread(reader, Ref(rel, 0, 128, 8, 0, 2, os.getpid()), outside)
    assert isinstance(exc, BadRef), exc
    inside = planted("fifo")                         # a FIFO under a ring's own name
    os.mkfifo(inside)
    exc = _read_in_thread(reader, Ref(inside.name, 0, 128, 8, 0, 2, os.getpid()), inside)
    assert isinstance(exc, BadRef) and "not a regular file" in str(exc), exc


def _header(slots: int, capacity: int, magic: bytes = MAGIC) -> bytes:
    return struct.pack(SEG_FORMAT, magic, VERSION, slots, capacity).ljust(64, b"\0")


def test_links_directories_and_foreign_or_truncated_files_are_refused(ring, planted):
    writer, reader = ring
    ref = writer.write(100, _fill)
    me = os.getpid()
    link = planted("link")
    link.symlink_to(SHM_DIR / ref.segment)           # the genuine ring, by another name
    folder = planted("dir")
    folder.mkdir()
    foreign = planted("foreign")
    foreign.write_bytes(_header(4, 4096, magic=b"NOTMIX3D") + bytes(4 * (64 + 4096)))
    truncated = planted("trunc")                     # a header promising 8 MB in a 4 kB file
    truncated.write_bytes(_header(8, 1 << 20) + bytes(4096 - 64))
    corrupt = planted("corrupt")
    corrupt.write_bytes(_header(1 << 31, 1 << 20))
    empty = planted("empty")
    empty.write_bytes(b"")
    for path, why in [(link, "cannot be opened"), (folder, "not a regular file"), (foreign, "not a mix3d ring"),
                      (truncated, "truncated"), (corrupt, "corrupt header"), (empty, "cannot be mapped")]:
        with pytest.raises(BadRef, match=why):
            reader.read(Ref(path.name, 0, 128, 16, 0, 0, me))
    with pytest.raises(ShmError):                    # missing is not forged: a container's /dev/shm
        reader.read(Ref(f"mix3d_{me}_missing_0", 0, 128, 16, 0, 0, me))
    np.testing.assert_array_equal(reader.read(ref), np.arange(100, dtype=np.uint8))


def _slot_payload(writer: ShmWriter, reader: ShmReader) -> np.ndarray:
    msg = contract.tensor_msg(np.arange(4096, dtype=np.float32), "t", 5)
    return reader.read(_serialize_into(msg, contract.TENSOR, writer))


@pytest.mark.parametrize("field,value", [("n", 1 << 31), ("n_skel", 1 << 40), ("entry_off", 8),
                                         ("entry_off", 1 << 20), ("entry_size", 1 << 20), ("duplicate", 0)])
def test_a_slot_table_that_does_not_fit_its_payload_is_refused(ring, field, value):
    writer, reader = ring
    good = _slot_payload(writer, reader)
    np.testing.assert_array_equal(contract.tensor_array(_parse_slot(good, contract.TENSOR)),
                                  np.arange(4096, dtype=np.float32))
    bad = good.copy()
    n_skel, n = struct.unpack_from("<QI", bad, 0)
    assert n == 1
    if field == "n":
        struct.pack_into("<I", bad, 8, value)
    elif field == "n_skel":
        struct.pack_into("<Q", bad, 0, value)
    elif field == "duplicate":       # a second entry for the same array, made room for in place
        k, off, size = struct.unpack_from("<IQQ", bad, 12)
        bad = np.concatenate([bad[:12 + 20 + n_skel], np.zeros(64, np.uint8), bad[12 + 20 + n_skel:]])
        struct.pack_into("<I", bad, 8, 2)
        bad[12 + 40: 12 + 40 + n_skel] = good[12 + 20: 12 + 20 + n_skel]
        struct.pack_into("<IQQ", bad, 12, k, off + 64, size)
        struct.pack_into("<IQQ", bad, 32, k, off + 64, size)
    else:
        struct.pack_into("<Q", bad, 12 + (4 if field == "entry_off" else 12), value)
    with pytest.raises(BadRef):
        _parse_slot(bad, contract.TENSOR)
