"""A minimal MCAP writer for one JSON channel: chunks, indexes, summary, CRCs.

It writes what :class:`mcap.writer.Writer` writes (chunk and message indexes,
statistics, summary offsets, CRCs; files that ``mcap``'s own readers and
Foxglove's ``@mcap/core`` accept) but takes a whole batch of encoded messages at a time
and compresses each chunk with zstd at :data:`ZSTD_LEVEL`. Every piece of work that holds
the GIL for long is announced to a :data:`Pace` callback first.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from itertools import chain, repeat
from typing import IO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts (and ends) with."""
CHUNK_SIZE = 1 << 18
"""Uncompressed size [bytes] of messages above which a chunk is finished (``mcap``'s
``Writer``: 1 MiB); a flush finishes the chunk in progress whatever its size. Smaller
than ``mcap``'s so that joining and checksumming a chunk (the pieces of the writer's
work that hold the GIL longest, in proportion to the chunk's size) stay well under a
control period."""

Pace = Callable[[float], object]
"""``pace(need)``: called by the writer thread before a piece of work that holds the GIL
for about ``need`` seconds. It may sleep, so that the piece does not start just before
a control step is due: :meth:`mmteleop.runtime.loop.ControlLoop.yield_to_step`, which the
control loop passes to the recorders it makes."""


def no_pace(need: float) -> None:
    return None


def _gil_seconds(n_bytes: int) -> float:
    """About how long a copy or checksum of ``n_bytes`` holds the GIL [s]."""
    return 5e-5 + 1e-9 * n_bytes
ZSTD_LEVEL = 1
"""zstd level of the chunks. zstandard releases the GIL while it compresses, so the
compression overlaps the control loop and what counts is the bytes written; the levels
compared (CPU per message, ratio, real-time factor) are in docs/performance.md."""


class CountingFile:
    """Thin wrapper of a binary file that counts the bytes handed to it.

    A plain Python object, so that tests can replace ``write`` on the instance.
    """

    def __init__(self, raw: IO[bytes]) -> None:
        self.raw = raw
        self.count = 0

    def write(self, data: bytes) -> int:
        n = self.raw.write(data)
        self.count += len(data)
        return n

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        self.raw.flush()

    def close(self) -> None:
        self.raw.close()


_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
"""A Message record up to its data: opcode, record length, channel id, sequence, log time,
publish time (the MCAP spec, https://mcap.dev/spec)."""
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")
"""A Message Index record up to its entries: opcode, record length, channel id, byte length
of the entries (each a little-endian uint64 log time and uint64 offset in the chunk)."""
_FOOTER_PREFIX = struct.Struct("<BQQQ")
"""The part of a Footer record the summary CRC covers: opcode, length, two offsets."""


def _record_bytes(*records: McapRecord) -> bytes:
    """The serialised records (``mcap``'s own encoding of each record type)."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return bytes(builder.end())


class McapWriter:
    """Writes an MCAP file (https://mcap.dev/spec), adding messages many at a time.

    The layout of ``mcap.writer.Writer`` with its defaults (zstd-compressed chunks of
    about :data:`CHUNK_SIZE`, a message index after each chunk, a summary with schemas,
    channels, statistics, chunk and metadata indexes and the summary offsets, a footer
    with the summary CRC), with two differences: schema and channel records are written
    in the data section outside any chunk, right away (so that a file cut anywhere after
    them still says what its messages are), and :meth:`add_messages` packs each message
    record with one ``struct`` call and builds the message index with numpy, where
    ``Writer.add_message`` runs Python code per message. Every
    other record is serialised by ``mcap``'s own record classes.

    Everything goes through ``out.write`` (never cached: tests replace it to simulate a
    full disk); the first exception stops the writer's user, which must then only close
    ``out``.

    Args:
        out: Binary file-like object, written sequentially from its current position 0.
        chunk_size: Uncompressed message bytes [bytes] above which a chunk is finished.
        pace: Called before each piece of a chunk's finishing that holds the GIL.
        overlap: Compress (and checksum) each full chunk on a thread of its own, which
            lets go of the GIL meanwhile, while the caller goes on adding messages; the
            chunk is written when the next one is finished, or at :meth:`flush` or
            :meth:`finish`. For a caller that runs flat out (a headless recording encodes
            in its own thread): the compression then runs on the other core.
    """

    def __init__(
        self, out: CountingFile, chunk_size: int = CHUNK_SIZE, pace: Pace = no_pace,
        overlap: bool = False,
    ) -> None:
        self._out = out
        self._pool = ThreadPoolExecutor(1, "mmteleop-zstd") if overlap else None
        self._compressing: tuple[Future[tuple[bytes, int]], tuple[int, int, int],
                                 dict[int, list[tuple[np.ndarray, np.ndarray]]]] | None = None
        self._pace = pace
        self._position = 0
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._message_count = 0
        self._channel_message_counts: dict[int, int] = {}
        self._message_start_time = 0
        self._message_end_time = 0
        self._new_chunk()

    def _new_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._chunk_bytes = 0
        self._chunk_start_time = 0
        self._chunk_end_time = 0
        self._chunk_index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}

    def _emit(self, data: bytes) -> None:
        self._out.write(data)
        self._position += len(data)

    def start(self, library: str, profile: str = "") -> None:
        """Write the magic bytes and the Header record."""
        self._emit(MCAP_MAGIC + _record_bytes(Header(profile=profile, library=library)))

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Write a Metadata record (indexed in the summary)."""
        data = _record_bytes(Metadata(name=name, metadata=metadata))
        self._metadata_indexes.append(
            MetadataIndex(offset=self._position, length=len(data), name=name)
        )
        self._emit(data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._emit(_record_bytes(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """Write a Channel record; returns its id (1, 2, ...)."""
        channel = Channel(
            id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
            schema_id=schema_id, metadata={},
        )
        self._channels.append(channel)
        self._emit(_record_bytes(channel))
        return channel.id

    def add_messages(
        self, channel_id: int, log_times: Sequence[int], datas: Sequence[bytes]
    ) -> None:
        """Add messages to the chunk in progress (``publish_time = log_time``, sequence 0).

        Finishes the chunk when it holds more than ``chunk_size`` bytes.

        Args:
            channel_id: A registered channel.
            log_times: Log time of each message [ns], each in ``[0, 2**64)``.
            datas: The messages.
        """
        n = len(datas)
        if n == 0:
            return
        lengths = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        headers = map(
            _MESSAGE_HEADER.pack, repeat(Opcode.MESSAGE, n), (lengths + 22).tolist(),
            repeat(channel_id, n), repeat(0, n), log_times, log_times,
        )
        self._parts += chain.from_iterable(zip(headers, datas))
        ends = np.cumsum(lengths + _MESSAGE_HEADER.size) + self._chunk_bytes
        offsets = ends - (lengths + _MESSAGE_HEADER.size)
        times = np.array(log_times, dtype=np.uint64)
        self._chunk_index.setdefault(channel_id, []).append((times, offsets))
        lo, hi = min(log_times), max(log_times)
        if self._chunk_bytes == 0:
            self._chunk_start_time, self._chunk_end_time = lo, hi
        else:
            self._chunk_start_time = min(self._chunk_start_time, lo)
            self._chunk_end_time = max(self._chunk_end_time, hi)
        if self._message_count == 0:
            self._message_start_time, self._message_end_time = lo, hi
        else:
            self._message_start_time = min(self._message_start_time, lo)
            self._message_end_time = max(self._message_end_time, hi)
        self._chunk_bytes = int(ends[-1])
        self._message_count += n
        self._channel_message_counts[channel_id] = (
            self._channel_message_counts.get(channel_id, 0) + n
        )
        if self._chunk_bytes > self._chunk_size:
            self._finish_chunk(wait=False)

    def _finish_chunk(self, wait: bool = True) -> None:
        """Compress and write the chunk in progress and its message index (if it has any).

        With ``overlap``, the chunk is compressed on the pool; ``wait`` (a flush, the end)
        writes it now, else the next chunk's finishing does.
        """
        self._write_compressed()
        if not self._parts:
            return
        pace, need = self._pace, _gil_seconds(self._chunk_bytes)
        pace(need)
        data = b"".join(self._parts)
        times = (self._chunk_start_time, self._chunk_end_time, len(data))
        index = self._chunk_index
        self._new_chunk()
        if self._pool is not None:
            try:
                future = self._pool.submit(self._compress, data)
            except RuntimeError:  # the interpreter exits (an atexit close): compress here
                self._pool = None
            else:
                self._compressing = (future, times, index)
                if wait:
                    self._write_compressed()
                return
        compressed = self._compressor.compress(data)  # zstandard lets go of the GIL
        pace(need)
        crc = zlib.crc32(data)
        self._write_chunk(compressed, crc, times, index)

    def _compress(self, data: bytes) -> tuple[bytes, int]:
        """The chunk's zstd bytes and CRC (both let go of the GIL for a chunk's size)."""
        return self._compressor.compress(data), zlib.crc32(data)

    def _write_compressed(self) -> None:
        """Write the chunk the pool compresses (``overlap``), if any, once it is done."""
        if self._compressing is None:
            return
        future, times, index = self._compressing
        self._compressing = None
        compressed, crc = future.result()
        self._write_chunk(compressed, crc, times, index)

    def _write_chunk(self, compressed: bytes, crc: int, times: tuple[int, int, int],
                     chunk_index: dict[int, list[tuple[np.ndarray, np.ndarray]]]) -> None:
        """Write a Chunk record and its message indexes; ``times``: start, end, size."""
        start_time, end_time, size = times
        self._pace(_gil_seconds(len(compressed)))
        chunk = _record_bytes(
            Chunk(
                compression="zstd", data=compressed,
                message_start_time=start_time, message_end_time=end_time,
                uncompressed_crc=crc, uncompressed_size=size,
            )
        )
        chunk_start = self._position
        self._emit(chunk)
        index_start = self._position
        indexes: list[bytes] = []
        index_offsets: dict[int, int] = {}
        for channel_id, batches in sorted(chunk_index.items()):
            entries = np.empty((sum(len(t) for t, _ in batches), 2), dtype="<u8")
            entries[:, 0] = np.concatenate([t for t, _ in batches])
            entries[:, 1] = np.concatenate([o for _, o in batches])
            body = entries.tobytes()
            index_offsets[channel_id] = index_start + sum(map(len, indexes))
            head = _MESSAGE_INDEX_HEADER.pack(
                Opcode.MESSAGE_INDEX, 6 + len(body), channel_id, len(body)
            )
            indexes.append(head + body)
        index = b"".join(indexes)
        self._emit(index)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_time, message_end_time=end_time,
                chunk_start_offset=chunk_start, chunk_length=len(chunk),
                message_index_offsets=index_offsets, message_index_length=len(index),
                compression="zstd", compressed_size=len(compressed),
                uncompressed_size=size,
            )
        )

    def flush(self) -> None:
        """Finish the chunk in progress (if any) and flush ``out``."""
        self._finish_chunk()
        self._out.flush()

    def finish(self) -> None:
        """Finish the chunk in progress, write Data End, the summary and the footer.

        Does not flush or close ``out``.
        """
        self._finish_chunk()
        if self._pool is not None:
            self._pool.shutdown(wait=False)
        self._emit(_record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self._position
        statistics = Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._message_start_time,
            message_end_time=self._message_end_time,
            channel_message_counts=dict(self._channel_message_counts),
        )
        groups: list[tuple[Opcode, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [statistics]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = b""
        offsets: list[McapRecord] = []
        for opcode, records in groups:
            if records:
                data = _record_bytes(*records)
                offsets.append(
                    SummaryOffset(
                        group_opcode=opcode, group_start=summary_start + len(summary),
                        group_length=len(data),
                    )
                )
                summary += data
        summary_offset_start = summary_start + len(summary)
        summary += _record_bytes(*offsets)
        crc = zlib.crc32(
            _FOOTER_PREFIX.pack(Opcode.FOOTER, 20, summary_start, summary_offset_start),
            zlib.crc32(summary),
        )
        footer = Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start,
            summary_crc=crc,
        )
        self._emit(summary + _record_bytes(footer) + MCAP_MAGIC)
