"""TFRecord framing: CRC vectors, round trips, damage detection, skipping, streaming, atomicity."""

from __future__ import annotations

import gzip
import io
import os
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drope_traj.womd import tfrecord
from drope_traj.womd.tfrecord import (
    ReadStats,
    TFRecordError,
    TFRecordWriter,
    crc32c,
    iter_records,
    iter_records_with_offsets,
    mask_crc,
    masked_crc32c,
    unmask_crc,
    write_records,
)

PAYLOADS = [b"", b"hello", bytes(range(256)) * 40, b"\x00" * 1000, b"last"]


def _framed(payloads: list[bytes]) -> bytes:
    out = io.BytesIO()
    for p in payloads:
        length = struct.pack("<Q", len(p))
        out.write(
            length
            + struct.pack("<I", masked_crc32c(length))
            + p
            + struct.pack("<I", masked_crc32c(p))
        )
    return out.getvalue()


def _offsets(payloads: list[bytes]) -> list[int]:
    offs, pos = [], 0
    for p in payloads:
        offs.append(pos)
        pos += len(p) + 16
    return offs


# --- CRC -----------------------------------------------------------------------------------------


def test_crc32c_check_value() -> None:
    assert crc32c(b"123456789") == 0xE3069283
    assert tfrecord._crc32c_python(b"123456789") == 0xE3069283
    data = os.urandom(3000)
    assert tfrecord._crc32c_python(data) == crc32c(data)


def test_mask_vectors_from_the_format_notes() -> None:
    assert masked_crc32c(b"") == 0xA282EAD8  # the mask constant itself
    assert _framed([b""]) == bytes.fromhex("000000000000000029039807d8ea82a2")
    for crc in (0, 1, 0xE3069283, 0xFFFFFFFF, 0x12345678):
        assert unmask_crc(mask_crc(crc)) == crc


def test_real_file_header_vectors(scenario_path: Path) -> None:
    head = scenario_path.read_bytes()[:12]
    assert head == bytes.fromhex("738a0e000000000019374411")
    data = scenario_path.read_bytes()
    assert struct.unpack("<I", data[-4:])[0] == 0x82B6FE07 == masked_crc32c(data[12:-4])


# --- round trips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("compression", [None, "gzip", "zlib"])
def test_write_read_round_trip(tmp_path: Path, compression: str | None) -> None:
    path = tmp_path / "r.tfrecord"
    assert write_records(path, PAYLOADS, compression=compression) == len(PAYLOADS)
    mode = {None: "auto", "gzip": "auto", "zlib": "zlib"}[compression]  # gzip is auto-detected
    stats = ReadStats()
    got = list(iter_records_with_offsets(path, compression=mode, stats=stats))
    assert [p for _, _, p in got] == PAYLOADS
    assert [i for i, _, _ in got] == list(range(len(PAYLOADS)))
    assert [o for _, o, _ in got] == _offsets(PAYLOADS)
    assert stats.records == len(PAYLOADS) and stats.skipped == 0
    assert stats.payload_bytes == sum(map(len, PAYLOADS))


def test_plain_writer_matches_reference_framing(tmp_path: Path) -> None:
    path = tmp_path / "r.tfrecord"
    write_records(path, PAYLOADS)
    assert path.read_bytes() == _framed(PAYLOADS)


def test_gzip_file_is_the_compressed_plain_stream(tmp_path: Path) -> None:
    path = tmp_path / "r.tfrecord.gz"
    write_records(path, PAYLOADS, compression="gzip")
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    assert gzip.decompress(path.read_bytes()) == _framed(PAYLOADS)
    # concatenated gzip members, as TF accepts
    two = tmp_path / "two.gz"
    two.write_bytes(gzip.compress(_framed(PAYLOADS[:2])) + gzip.compress(_framed(PAYLOADS[2:])))
    assert list(iter_records(two)) == PAYLOADS


def test_gzip_read_as_plain_fails_on_the_length_crc(tmp_path: Path) -> None:
    path = tmp_path / "r.gz"
    write_records(path, PAYLOADS, compression="gzip")
    with pytest.raises(TFRecordError, match="length CRC mismatch") as info:
        list(iter_records(path, compression="none"))
    assert (info.value.record_index, info.value.offset) == (0, 0)


def test_real_file_round_trips_through_writer(tmp_path: Path, scenario_path: Path) -> None:
    out = tmp_path / "copy.tfrecord"
    write_records(out, iter_records(scenario_path))
    assert out.read_bytes() == scenario_path.read_bytes()


def test_file_objects_are_accepted() -> None:
    assert list(iter_records(io.BytesIO(_framed(PAYLOADS)))) == PAYLOADS
    assert list(iter_records(io.BytesIO(gzip.compress(_framed(PAYLOADS))))) == PAYLOADS


# --- damage --------------------------------------------------------------------------------------


def _write(tmp_path: Path, data: bytes) -> Path:
    path = tmp_path / "damaged.tfrecord"
    path.write_bytes(data)
    return path


def _flip(data: bytes, pos: int) -> bytes:
    out = bytearray(data)
    out[pos] ^= 0x5A
    return bytes(out)


@pytest.mark.parametrize(
    "where, reason",
    [(3, "length CRC"), (9, "length CRC"), (12 + 7, "payload CRC"), (12 + 5 + 1, "payload CRC")],
)
def test_flipped_byte_in_record_1(tmp_path: Path, where: int, reason: str) -> None:
    data = _framed(PAYLOADS)
    start = _offsets(PAYLOADS)[2]  # third record (index 2), 10240-byte payload
    path = _write(tmp_path, _flip(data, start + where))
    with pytest.raises(TFRecordError, match=reason) as info:
        list(iter_records(path))
    err = info.value
    assert (err.path, err.record_index, err.offset) == (str(path), 2, start)
    assert f"record 2 at byte offset {start}" in str(err) and str(path) in str(err)

    stats = ReadStats()
    got = list(iter_records_with_offsets(path, skip_corrupt=True, stats=stats))
    assert [p for _, _, p in got] == PAYLOADS[:2] + PAYLOADS[3:]
    assert [i for i, _, _ in got] == [0, 1, 3, 4]  # a skipped record keeps its index
    assert stats.skipped == 1 and stats.records == 4 and len(stats.errors) == 1
    assert stats.stream_bytes == len(data)


@pytest.mark.parametrize("cut", [1, 4, 5, 100, 10240 + 3, 10240 + 12, 10240 + 15])
def test_truncation(tmp_path: Path, cut: int) -> None:
    payloads = PAYLOADS[:3]
    data = _framed(payloads)
    start = _offsets(payloads)[2]
    path = _write(tmp_path, data[: start + cut])
    expected = "stray bytes" if cut < 12 else "truncated record"
    with pytest.raises(TFRecordError, match=expected) as info:
        list(iter_records(path))
    assert (info.value.record_index, info.value.offset) == (2, start)
    stats = ReadStats()
    assert list(iter_records(path, skip_corrupt=True, stats=stats)) == payloads[:2]
    assert stats.skipped == 1


def test_trailing_bytes_strict_and_lenient(tmp_path: Path) -> None:
    data = _framed(PAYLOADS[:2])
    path = _write(tmp_path, data + b"junk")
    with pytest.raises(TFRecordError, match="4 stray bytes"):
        list(iter_records(path))
    stats = ReadStats()
    assert list(iter_records(path, strict_trailing=False, stats=stats)) == PAYLOADS[:2]
    assert stats.trailing_bytes == 4 and stats.skipped == 0 and len(stats.errors) == 1


def test_resync_after_garbage_between_records(tmp_path: Path) -> None:
    data = _framed(PAYLOADS[:2]) + os.urandom(777) + _framed(PAYLOADS[2:])
    path = _write(tmp_path, data)
    stats = ReadStats()
    got = list(iter_records_with_offsets(path, skip_corrupt=True, stats=stats))
    assert [p for _, _, p in got] == PAYLOADS
    assert stats.skipped == 1 and stats.stream_bytes == len(data)
    assert got[2][1] == len(_framed(PAYLOADS[:2])) + 777


def test_length_bound_rejects_huge_lengths(tmp_path: Path) -> None:
    path = _write(tmp_path, _framed([b"x" * 100]))
    with pytest.raises(TFRecordError, match="exceeds the bound"):
        list(iter_records(path, max_record_bytes=50))
    # A header that claims 2**40 bytes (with a valid CRC) must not allocate: it is rejected.
    length = struct.pack("<Q", 2**40)
    path = _write(tmp_path, length + struct.pack("<I", masked_crc32c(length)) + b"abc")
    with pytest.raises(TFRecordError, match="exceeds the bound"):
        list(iter_records(path))


def test_truncated_gzip(tmp_path: Path) -> None:
    big = [os.urandom(50_000) for _ in range(3)]
    path = tmp_path / "r.gz"
    write_records(path, big, compression="gzip")
    _write(tmp_path, path.read_bytes()[:-1000])
    with pytest.raises(TFRecordError, match="decompression failed|truncated") as info:
        list(iter_records(tmp_path / "damaged.tfrecord"))
    assert info.value.compressed and "uncompressed byte offset" in str(info.value)


def test_unknown_compression_is_a_value_error(tmp_path: Path) -> None:
    path = _write(tmp_path, _framed(PAYLOADS))
    with pytest.raises(ValueError, match="compression"):
        list(iter_records(path, compression="bz2"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="compression"):
        TFRecordWriter(tmp_path / "x", compression="lz4")


# --- writer atomicity ----------------------------------------------------------------------------


def test_writer_leaves_nothing_on_error(tmp_path: Path) -> None:
    path = tmp_path / "out.tfrecord"
    with pytest.raises(RuntimeError), TFRecordWriter(path) as writer:
        writer.write(b"abc")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_output_has_normal_permissions(tmp_path: Path) -> None:
    path = tmp_path / "out.tfrecord"
    write_records(path, [b"x"])
    reference = tmp_path / "reference"
    reference.write_bytes(b"")
    assert path.stat().st_mode == reference.stat().st_mode  # not mkstemp's 0600


def test_writer_keeps_previous_file_until_close(tmp_path: Path) -> None:
    path = tmp_path / "out.tfrecord"
    write_records(path, [b"old"])
    writer = TFRecordWriter(path)
    writer.write(b"new")
    assert list(iter_records(path)) == [b"old"]
    writer.close()
    assert list(iter_records(path)) == [b"new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.tfrecord"]
    with pytest.raises(ValueError, match="closed"):
        writer.write(b"more")


# --- streaming -----------------------------------------------------------------------------------


class _CountingReader(io.RawIOBase):
    """A raw stream that records how many bytes were pulled from it."""

    def __init__(self, data: bytes) -> None:
        self._inner = io.BytesIO(data)
        self.consumed = 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = self._inner.readinto(buffer)
        self.consumed += n
        return n


@pytest.mark.parametrize("compress", [False, True])
def test_reading_is_streaming(compress: bool) -> None:
    payloads = [os.urandom(1 << 20) for _ in range(8)]  # 8 MiB, incompressible
    data = _framed(payloads)
    if compress:
        data = gzip.compress(data, compresslevel=1)
    source = _CountingReader(data)
    records = iter_records(source)
    assert next(records) == payloads[0]
    # only the first record (plus read-ahead buffers) has been pulled from the source
    assert source.consumed < 2.5 * (1 << 20) < len(data) / 3
    assert next(records) == payloads[1]
    assert source.consumed < 3.5 * (1 << 20)


# --- property tests ------------------------------------------------------------------------------


@settings(max_examples=300, deadline=5000, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.binary(max_size=600), skip=st.booleans(), strict=st.booleans())
def test_random_bytes_only_raise_tfrecord_error(data: bytes, skip: bool, strict: bool) -> None:
    for blob in (data, b"\x1f\x8b" + data):  # also exercise the gzip path
        stats = ReadStats()
        try:
            out = list(
                iter_records(
                    io.BytesIO(blob), skip_corrupt=skip, strict_trailing=strict, stats=stats
                )
            )
        except TFRecordError as err:
            assert err.path == "<stream>" or err.path
            continue
        assert stats.records == len(out)


_VALID = _framed(PAYLOADS)


@settings(max_examples=200, deadline=5000)
@given(
    flips=st.lists(st.tuples(st.integers(0, len(_VALID) - 1), st.integers(1, 255)), max_size=4),
    cut=st.integers(0, len(_VALID)),
)
def test_damaged_files_never_yield_garbage(flips: list[tuple[int, int]], cut: int) -> None:
    data = bytearray(_VALID)
    for pos, mask in flips:
        data[pos] ^= mask
    data = bytes(data[:cut])
    stats = ReadStats()
    got = list(iter_records(io.BytesIO(data), skip_corrupt=True, stats=stats, compression="none"))
    assert all(p in PAYLOADS for p in got)  # CRCs guarantee no damaged payload gets through
    if data == _VALID[: len(data)] and cut == len(_VALID):
        assert got == PAYLOADS and stats.skipped == 0
    try:
        strict = list(iter_records(io.BytesIO(data), compression="none"))
    except TFRecordError:
        assert stats.skipped >= 1
    else:
        assert strict == got and stats.skipped == 0


@settings(max_examples=50, deadline=5000)
@given(
    payloads=st.lists(st.binary(max_size=300), max_size=6),
    compression=st.sampled_from([None, "gzip", "zlib"]),
)
def test_round_trip_property(
    tmp_path_factory, payloads: list[bytes], compression: str | None
) -> None:
    path = tmp_path_factory.mktemp("rt") / "p.tfrecord"
    write_records(path, payloads, compression=compression)
    mode = "zlib" if compression == "zlib" else "auto"
    assert list(iter_records(path, compression=mode)) == payloads
