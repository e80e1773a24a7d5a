"""TFRecord files without TensorFlow: streaming reader, atomic writer, masked CRC32C.

A TFRecord file is a bare sequence of records, each framed as (little-endian)::

    uint64 length | uint32 masked_crc32c(length) | payload[length] | uint32 masked_crc32c(payload)

There is no header, index or footer. GZIP/ZLIB files compress the *whole* framed stream, so a
compressed file is decompressed on the fly and then read exactly like a plain one.

Design choices (see ``docs/womd-format.md`` §1 of the shared notes):

* Reading streams record by record: memory is bounded by the largest record, never the file.
* Both CRCs are verified, and the length CRC is checked *before* the length is trusted; the
  length is then bounded (``max_record_bytes``, 2 GiB by default, protobuf's message limit) so a
  damaged file cannot trigger a huge allocation.
* Every kind of damage raises :class:`TFRecordError`, the one documented error type, naming the
  file, record index and byte offset. ``skip_corrupt=True`` instead skips the bad record, counts
  it in :class:`ReadStats`, and re-synchronises on the next valid record header.
* A damaged gzip/zlib stream (cut short, or corrupt deflate data) cannot be re-synchronised:
  the records before the damage are yielded, then the damage raises, or under ``skip_corrupt``
  counts as one skipped record (named by file, record index and uncompressed offset) and the
  file ends there.
* Unlike ``tf.data.TFRecordDataset``, 1-11 stray bytes at the end of a file are an error by
  default (``strict_trailing=True``), not silently ignored.

References: TensorFlow ``core/lib/io/record_writer.cc`` (framing and mask constant);
RFC 3720 appendix B.4 (CRC32C, the Castagnoli polynomial).
"""

from __future__ import annotations

import contextlib
import gzip
import io
import logging
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal

from drope_traj.core.errors import DataError
from drope_traj.core.fileio import AtomicFile

log = logging.getLogger(__name__)

__all__ = [
    "MAX_RECORD_BYTES",
    "ReadStats",
    "TFRecordError",
    "TFRecordWriter",
    "crc32c",
    "iter_records",
    "iter_records_with_offsets",
    "mask_crc",
    "masked_crc32c",
    "unmask_crc",
    "write_records",
]

Compression = Literal["auto", "none", "gzip", "zlib"]

#: Upper bound on a record's payload size: protobuf cannot parse messages of 2 GiB or more.
MAX_RECORD_BYTES = 2**31 - 1

_MASK_DELTA = 0xA282EAD8
_HEADER = struct.Struct("<QI")  # length, masked CRC of the 8 length bytes
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_GZIP_MAGIC = b"\x1f\x8b"
_CHUNK = 1 << 20  # read size for decompression and re-synchronisation scans


# ------------------------------------------------------------------------------------------------
# CRC32C
# ------------------------------------------------------------------------------------------------


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


def _crc32c_python(data: bytes | bytearray | memoryview) -> int:
    """Table-driven CRC32C, used only when ``google-crc32c`` is not installed (~0.2 s/MB)."""
    table = _PY_TABLE
    crc = 0xFFFFFFFF
    for byte in bytes(data):
        crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


try:
    import google_crc32c as _gcrc

    def crc32c(data: bytes | bytearray | memoryview) -> int:
        """CRC32C (Castagnoli) of ``data``; ``crc32c(b"123456789") == 0xE3069283``."""
        return _gcrc.value(data)

    CRC_BACKEND = f"google_crc32c ({_gcrc.implementation})"
except ImportError:  # pragma: no cover - the dependency is declared; this keeps CRCs correct
    _PY_TABLE = _make_crc_table()
    crc32c = _crc32c_python
    CRC_BACKEND = "pure-python"
    log.warning("google-crc32c is not installed: CRC32C falls back to slow pure Python")
else:
    _PY_TABLE = _make_crc_table()


def mask_crc(crc: int) -> int:
    """TFRecord's CRC mask: rotate right by 15 bits, then add ``0xA282EAD8`` modulo 2**32."""
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + _MASK_DELTA) & 0xFFFFFFFF


def unmask_crc(masked: int) -> int:
    """Inverse of :func:`mask_crc`."""
    rot = (masked - _MASK_DELTA) & 0xFFFFFFFF
    return ((rot >> 17) | (rot << 15)) & 0xFFFFFFFF


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The masked CRC32C stored in TFRecord framing."""
    return mask_crc(crc32c(data))


# ------------------------------------------------------------------------------------------------
# Errors and statistics
# ------------------------------------------------------------------------------------------------


class TFRecordError(DataError):
    """A TFRecord file is corrupt, truncated, or not a TFRecord file at all.

    Attributes:
        path: the file (or stream name) being read.
        record_index: 0-based index of the record where the damage was found (a damaged span
            that the reader re-synchronised over counts as one record).
        offset: byte offset of that record's first byte in the (decompressed) record stream.
        reason: what is wrong, without the location.
        compressed: True when ``offset`` refers to the decompressed stream of a gzip/zlib file.
    """

    def __init__(
        self, path: str, record_index: int, offset: int, reason: str, compressed: bool = False
    ) -> None:
        self.path = path
        self.record_index = record_index
        self.offset = offset
        self.reason = reason
        self.compressed = compressed
        where = "uncompressed byte offset" if compressed else "byte offset"
        super().__init__(f"{path}: record {record_index} at {where} {offset}: {reason}")

    def __reduce__(self):  # keep the error picklable across process pools
        return (
            type(self),
            (self.path, self.record_index, self.offset, self.reason, self.compressed),
        )


@dataclass
class ReadStats:
    """Counters filled in while reading; pass one instance to several reads to accumulate.

    Attributes:
        files: files opened.
        records: good records yielded.
        skipped: damaged records (or damaged spans) skipped under ``skip_corrupt=True``.
        payload_bytes: payload bytes of the good records.
        stream_bytes: framed bytes consumed from the (decompressed) stream, good or bad.
        trailing_bytes: stray bytes (1-11) after the last record that were tolerated.
        errors: the message of every skipped or tolerated problem, in order.
    """

    files: int = 0
    records: int = 0
    skipped: int = 0
    payload_bytes: int = 0
    stream_bytes: int = 0
    trailing_bytes: int = 0
    errors: list[str] = field(default_factory=list)


# ------------------------------------------------------------------------------------------------
# Decompression helpers
# ------------------------------------------------------------------------------------------------


class _ZlibReader(io.RawIOBase):
    """Streaming ZLIB decompression as a readable raw stream (``zlib.decompressobj``)."""

    def __init__(self, raw: BinaryIO) -> None:
        super().__init__()
        self._raw = raw
        self._dec = zlib.decompressobj()
        self._pending = b""
        self._failed: zlib.error | None = None

    def _inflate(self, data: bytes) -> bytes:
        """Decompress; on damage, salvage the output before it (in steps of 16 bytes: a lost
        remainder is too short to hold a whole record) and raise the error on the next read."""
        snapshot = self._dec.copy()
        try:
            return self._dec.decompress(data, _CHUNK)
        except zlib.error as exc:
            self._dec, out = snapshot, bytearray()
            try:
                while len(out) < _CHUNK:
                    piece = self._dec.decompress(data, 16)
                    if not piece:
                        break
                    out += piece
                    data = self._dec.unconsumed_tail
            except zlib.error:
                pass
            self._failed = exc
            if not out:
                raise
            return bytes(out)

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:  # type: ignore[override]
        view = memoryview(buffer).cast("B")
        while not self._pending:
            if self._dec.eof:
                return 0
            if self._failed is not None:
                raise self._failed
            data = self._dec.unconsumed_tail or self._raw.read(_CHUNK)
            if not data:
                raise EOFError("zlib stream ended before its end-of-stream marker")
            self._pending = self._inflate(data)
        n = min(len(view), len(self._pending))
        view[:n] = self._pending[:n]
        self._pending = self._pending[n:]
        return n


_DECOMPRESSION_ERRORS = (EOFError, zlib.error, gzip.BadGzipFile)


class _StreamLost(Exception):
    """Internal: a compressed stream cannot be decompressed past this point (carries the error)."""

    def __init__(self, error: TFRecordError) -> None:
        super().__init__(str(error))
        self.error = error


# ------------------------------------------------------------------------------------------------
# Reader
# ------------------------------------------------------------------------------------------------


class _Source:
    """A byte stream with a push-back buffer and a running offset.

    The fast path reads straight from the underlying (buffered) file; the buffer is only used
    while re-synchronising after a damaged header, where bytes are peeked at and given back.
    """

    def __init__(self, fileobj: BinaryIO) -> None:
        self._f = fileobj
        self._buf = bytearray()
        self.offset = 0  # stream offset of the next byte ``read`` returns

    def read(self, n: int) -> bytes:
        if not self._buf:
            data = self._read_file(n)
        else:
            data = bytes(self._buf[:n])
            del self._buf[:n]
            if len(data) < n:
                data += self._read_file(n - len(data))
        self.offset += len(data)
        return data

    def _read_file(self, n: int) -> bytes:
        """Read up to ``n`` bytes, looping because raw/decompressing streams may return less."""
        first = self._f.read(n)
        if len(first) == n or not first:
            return first
        parts = [first]
        got = len(first)
        while got < n:
            more = self._f.read(n - got)
            if not more:
                break
            parts.append(more)
            got += len(more)
        return b"".join(parts)

    def fill(self, n: int) -> bytearray:
        """Make at least ``n`` bytes available to :meth:`peek` (fewer at end of stream)."""
        if len(self._buf) < n:
            self._buf += self._read_file(n - len(self._buf))
        return self._buf

    def consume(self, n: int) -> None:
        del self._buf[:n]
        self.offset += n

    def unread(self, data: bytes) -> None:
        self._buf[:0] = data
        self.offset -= len(data)


def _resolve_compression(fileobj: BinaryIO, compression: Compression) -> str:
    if compression not in ("auto", "none", "gzip", "zlib"):
        raise ValueError(
            f"compression must be 'auto', 'none', 'gzip' or 'zlib', got {compression!r}"
        )
    if compression != "auto":
        return compression
    # ZLIB has no reliable magic number, so only gzip is auto-detected.
    peek = fileobj.peek(2)[:2] if hasattr(fileobj, "peek") else b""
    return "gzip" if peek == _GZIP_MAGIC else "none"


def _open_stream(fileobj: BinaryIO, kind: str) -> BinaryIO:
    if kind == "gzip":
        return gzip.GzipFile(fileobj=fileobj, mode="rb")  # type: ignore[return-value]
    if kind == "zlib":
        return io.BufferedReader(_ZlibReader(fileobj), buffer_size=_CHUNK)  # type: ignore[return-value]
    return fileobj


def iter_records_with_offsets(
    source: str | os.PathLike | BinaryIO,
    *,
    skip_corrupt: bool = False,
    compression: Compression = "auto",
    strict_trailing: bool = True,
    stats: ReadStats | None = None,
    max_record_bytes: int = MAX_RECORD_BYTES,
) -> Iterator[tuple[int, int, bytes]]:
    """Stream ``(record_index, offset, payload)`` from a TFRecord file.

    Args:
        source: a path, or a binary file object opened for reading (not closed here).
        skip_corrupt: skip damaged records instead of raising; each is counted in
            ``stats.skipped`` and logged. After a damaged header the reader scans forward for the
            next position where a header *and* its payload both verify.
        compression: ``"auto"`` (gzip detected by its magic bytes, else plain), ``"none"``,
            ``"gzip"`` or ``"zlib"`` (never auto-detected: zlib has no reliable magic).
        strict_trailing: 1-11 stray bytes after the last record raise (``True``) or are logged
            and ignored like TensorFlow does (``False``).
        stats: optional counters to update in place.
        max_record_bytes: reject larger length fields as corrupt.

    Yields:
        ``(record_index, offset, payload)``: offsets are in the decompressed stream.

    Raises:
        TFRecordError: on any damage unless ``skip_corrupt`` (or ``strict_trailing=False`` for
            stray trailing bytes) says otherwise.
    """
    stats = stats if stats is not None else ReadStats()
    opened: contextlib.AbstractContextManager[BinaryIO]
    if isinstance(source, (str, os.PathLike)):
        name = os.fspath(source)
        opened = open(name, "rb")  # closed here
    else:  # the caller's file object stays open; peeking needs a buffered reader
        name = str(getattr(source, "name", "<stream>"))
        if not hasattr(source, "peek"):
            source = io.BufferedReader(source)  # type: ignore[arg-type]
        opened = contextlib.nullcontext(source)
    with opened as raw:
        kind = _resolve_compression(raw, compression)
        stats.files += 1
        stream = _Source(_open_stream(raw, kind))
        compressed = kind != "none"
        yield from _RecordReader(
            stream, name, compressed, skip_corrupt, strict_trailing, stats, max_record_bytes
        )


def iter_records(source: str | os.PathLike | BinaryIO, **options: Any) -> Iterator[bytes]:
    """Stream the payloads of a TFRecord file.

    ``options`` are the keyword arguments of :func:`iter_records_with_offsets` (checked when
    called, as there).
    """
    return (payload for _, _, payload in iter_records_with_offsets(source, **options))


@dataclass
class _RecordReader:
    """The reading loop of womd-format.md §1.2, with damage handling and re-synchronisation."""

    src: _Source
    name: str
    compressed: bool  # offsets refer to the decompressed stream
    skip_corrupt: bool
    strict_trailing: bool
    stats: ReadStats
    max_bytes: int  # larger length fields are corrupt
    index: int = 0  # of the next record
    good_here: int = 0  # good records of this file (``stats`` may span several)

    def _error(self, offset: int, reason: str) -> TFRecordError:
        return TFRecordError(self.name, self.index, offset, reason, self.compressed)

    def _skip(self, err: TFRecordError) -> None:
        """Raise ``err``, or count it as a skipped record when skipping is on."""
        if not self.skip_corrupt:
            raise err
        self.stats.skipped += 1
        self.stats.errors.append(str(err))
        log.warning("skipping damaged record: %s", err)
        self.index += 1

    def _lost(self, offset: int, exc: BaseException) -> _StreamLost:
        return _StreamLost(
            self._error(
                offset,
                f"decompression failed: {exc} (the rest of the file cannot be read; "
                f"{self.good_here} records before this point were read)",
            )
        )

    def _read(self, n: int, offset: int) -> bytes:
        try:
            return self.src.read(n)
        except _DECOMPRESSION_ERRORS as exc:
            raise self._lost(offset, exc) from exc

    def __iter__(self) -> Iterator[tuple[int, int, bytes]]:
        """Records in order. Damage to a compressed stream (a truncated or corrupt gzip/zlib file)
        ends the file: the records before it are yielded, then the damage raises, or under
        ``skip_corrupt`` counts as one skipped record and the reading stops there."""
        try:
            yield from self._records()
        except _StreamLost as lost:
            self._skip(lost.error)

    def _records(self) -> Iterator[tuple[int, int, bytes]]:
        while True:
            start = self.src.offset
            header = self._read(_HEADER.size, start)
            if not header:
                return  # clean end at a record boundary
            if len(header) < _HEADER.size:
                self._trailing(start, len(header))
                return
            length, length_crc = _HEADER.unpack(header)
            crc_ok = masked_crc32c(header[:8]) == length_crc
            if not crc_ok or length > self.max_bytes:
                reason = (
                    f"record length {length} exceeds the bound {self.max_bytes}"
                    if crc_ok
                    else "length CRC mismatch (corrupt header, or not a TFRecord file; "
                    "a compressed file read with compression='none' fails here)"
                )
                self._skip(self._error(start, reason))
                if not self._resync(header):
                    return
                continue
            payload = self._read(length, start)
            crc_bytes = self._read(4, start)
            if len(payload) < length or len(crc_bytes) < 4:
                got = len(payload) + len(crc_bytes)
                self.stats.stream_bytes += len(header) + got
                self._skip(
                    self._error(
                        start,
                        f"truncated record: header says {length} payload bytes + 4 CRC bytes, "
                        f"only {got} left",
                    )
                )
                return
            self.stats.stream_bytes += length + 16
            if masked_crc32c(payload) != _U32.unpack(crc_bytes)[0]:
                self._skip(self._error(start, "payload CRC mismatch (corrupt payload)"))
                continue
            self.stats.records += 1
            self.good_here += 1
            self.stats.payload_bytes += length
            yield self.index, start, payload
            self.index += 1

    def _trailing(self, start: int, n: int) -> None:
        err = self._error(start, f"{n} stray bytes after the last record (truncated header?)")
        self.stats.stream_bytes += n
        if self.strict_trailing and not self.skip_corrupt:
            raise err
        if self.skip_corrupt and self.strict_trailing:
            self._skip(err)
            return
        self.stats.trailing_bytes += n
        self.stats.errors.append(str(err))
        log.warning("ignoring %s", err)

    def _resync(self, bad_header: bytes) -> bool:
        """Scan forward for the next offset whose header and payload both verify.

        Candidates are pre-filtered cheaply: a length below 2**31 has zero upper four bytes.
        Returns False when the stream ends without another valid record.
        """
        src = self.src
        src.unread(bad_header[1:])
        self.stats.stream_bytes += 1  # the bad header's first byte; the rest is scanned below
        while True:
            try:
                buf = src.fill(_CHUNK)
            except _DECOMPRESSION_ERRORS as exc:
                raise self._lost(src.offset, exc) from exc
            if len(buf) < _HEADER.size:
                self.stats.stream_bytes += len(buf)
                src.consume(len(buf))
                return False
            limit = len(buf) - _HEADER.size + 1  # candidate starts with a full header available
            pos = 0
            while pos < limit:
                hit = buf.find(b"\x00\x00\x00\x00", pos + 4, limit + 7)
                if hit < 0:
                    pos = limit
                    break
                cand = hit - 4  # >= pos by construction of the search window
                if self._candidate_ok(buf, cand):
                    self.stats.stream_bytes += cand
                    src.consume(cand)
                    return True
                buf = src.fill(_CHUNK)  # _candidate_ok may have grown the buffer
                pos = cand + 1
            self.stats.stream_bytes += pos
            src.consume(pos)

    def _candidate_ok(self, buf: bytearray, cand: int) -> bool:
        length, length_crc = _HEADER.unpack_from(buf, cand)
        if length > self.max_bytes or masked_crc32c(buf[cand : cand + 8]) != length_crc:
            return False
        try:
            buf = self.src.fill(cand + 16 + length)
        except _DECOMPRESSION_ERRORS:
            return False
        if len(buf) < cand + 16 + length:
            return False
        start = cand + _HEADER.size
        stored = _U32.unpack_from(buf, start + length)[0]
        return masked_crc32c(memoryview(buf)[start : start + length]) == stored


# ------------------------------------------------------------------------------------------------
# Writer
# ------------------------------------------------------------------------------------------------


def _frame(payload: bytes | bytearray | memoryview) -> tuple[bytes, bytes]:
    length = _U64.pack(len(payload))
    header = length + _U32.pack(masked_crc32c(length))
    return header, _U32.pack(masked_crc32c(payload))


class TFRecordWriter:
    """Write a TFRecord file atomically: nothing appears under ``path`` unless ``close`` succeeds.

    Records go to an :class:`~drope_traj.core.fileio.AtomicFile` (a temporary in the same
    directory), which ``close`` commits. Leaving the ``with`` block by an exception deletes the
    temporary file and leaves any previous ``path`` untouched.

    Args:
        path: destination file.
        compression: ``None``/``"none"``, ``"gzip"`` (deterministic: mtime 0) or ``"zlib"``.

    Example:
        >>> with TFRecordWriter("out.tfrecord") as w:  # doctest: +SKIP
        ...     w.write(scenario.SerializeToString())
    """

    def __init__(self, path: str | os.PathLike, compression: str | None = None) -> None:
        if compression not in (None, "none", "gzip", "zlib"):
            raise ValueError(f"compression must be None, 'gzip' or 'zlib', got {compression!r}")
        self.path = Path(path)
        self.compression = None if compression == "none" else compression
        self.records = 0
        self._file = AtomicFile(self.path)
        self._raw = self._file.file
        self._zlib = zlib.compressobj() if self.compression == "zlib" else None
        self._gzip = (
            gzip.GzipFile(fileobj=self._raw, mode="wb", mtime=0, filename="")
            if self.compression == "gzip"
            else None
        )
        self._closed = False

    def write(self, payload: bytes | bytearray | memoryview) -> None:
        """Append one record."""
        if self._closed:
            raise ValueError(f"write to closed TFRecordWriter for {self.path}")
        header, footer = _frame(payload)
        for part in (header, payload, footer):
            self._emit(part)
        self.records += 1

    def _emit(self, data: bytes | bytearray | memoryview) -> None:
        if self._gzip is not None:
            self._gzip.write(data)
        elif self._zlib is not None:
            self._raw.write(self._zlib.compress(data))
        else:
            self._raw.write(data)

    def close(self) -> None:
        """Finish the stream and move it to its final name."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._gzip is not None:
                self._gzip.close()
            elif self._zlib is not None:
                self._raw.write(self._zlib.flush())
            self._file.commit()
        except BaseException:
            self._discard()
            raise

    def abort(self) -> None:
        """Drop everything written so far; ``path`` is left as it was."""
        if not self._closed:
            self._closed = True
            self._discard()

    def _discard(self) -> None:
        self._file.abort()

    def __enter__(self) -> TFRecordWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.abort()


def write_records(
    path: str | os.PathLike, payloads: Iterable[bytes], compression: str | None = None
) -> int:
    """Write ``payloads`` to a TFRecord file atomically and return how many were written."""
    with TFRecordWriter(path, compression=compression) as writer:
        for payload in payloads:
            writer.write(payload)
    return writer.records
