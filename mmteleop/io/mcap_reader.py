"""A bounded, damage-tolerant pass over an MCAP file's records.

Recordings come from anywhere (a download, a colleague's e-mail), so reading one must
never cost unbounded memory and one damaged byte must not lose the rest of the file:

* no record may declare more than :data:`MAX_RECORD_BYTES`, and no chunk more than
  :data:`MAX_CHUNK_BYTES` once decompressed; a chunk is decompressed in a stream that
  stops at that size, whatever its zstd frame claims (a "decompression bomb" is refused
  with a one-line reason, never allocated);
* a chunk that fails its CRC, does not decompress or does not parse is skipped, and the
  scan goes on with the next record; what was skipped is said, with its time span;
* where the record framing itself is broken (a damaged length), the scan stops there:
  what came before is kept and the file is reported as cut short.
"""

from __future__ import annotations

import dataclasses
import io
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import RecordLengthLimitExceeded
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from mmteleop.exceptions import RecordingError, one_line
from mmteleop.io.mcap_writer import MCAP_MAGIC

__all__ = ["MAX_CHUNK_BYTES", "MAX_RECORD_BYTES", "McapContents", "scan_mcap"]

MAX_RECORD_BYTES = 64 << 20
"""Largest record length [bytes] a file may declare (the recorder writes chunks of
about 0.25 MiB; ``mcap``'s own writer 1 MiB)."""
MAX_CHUNK_BYTES = 64 << 20
"""Largest uncompressed size [bytes] of one chunk."""


class _BadChunk(Exception):
    """A chunk that cannot be used; the message says why, in a few words."""


@dataclass
class McapContents:
    """The records of one pass over an MCAP file.

    Attributes:
        metadata: The first metadata record of the given name, or None.
        schemas: Schemas by id.
        channels: Channels by id.
        messages: Messages in file order, from the chunks that could be read.
        complete: The file ends with a valid footer.
        skipped: One line per piece of damage: a chunk skipped, or where the scan stopped.
    """

    metadata: dict[str, str] | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    complete: bool = False
    skipped: list[str] = field(default_factory=list)

    def add(self, record: object, metadata_name: str) -> None:
        """Keep one record (metadata of another name and index records are dropped)."""
        if isinstance(record, Message):
            self.messages.append(record)
        elif isinstance(record, Metadata) and record.name == metadata_name:
            if self.metadata is None:
                self.metadata = dict(record.metadata)
        elif isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Footer):
            self.complete = True


def _decompress(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed into at most :data:`MAX_CHUNK_BYTES` bytes."""
    size = chunk.uncompressed_size
    if size > MAX_CHUNK_BYTES:
        raise _BadChunk(f"declares {size} bytes uncompressed, over the limit of "
                        f"{MAX_CHUNK_BYTES}")
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        try:
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as reader:
                data = reader.read(size + 1)
        except zstandard.ZstdError as exc:
            raise _BadChunk(f"does not decompress: {one_line(exc)}") from None
    else:
        raise _BadChunk(f"uses compression {chunk.compression!r}, which mmteleop never writes")
    if len(data) != size:
        raise _BadChunk(f"decompresses to {'more' if len(data) > size else 'fewer'} bytes "
                        f"than the {size} it declares")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _BadChunk("fails its CRC")
    return data


def _chunk_records(chunk: Chunk) -> list[object]:
    data = _decompress(chunk)
    try:
        return list(breakup_chunk(dataclasses.replace(chunk, compression="", data=data)))
    except Exception as exc:  # a damaged inner record, whatever the parser makes of it
        raise _BadChunk(f"holds a damaged record ({type(exc).__name__})") from None


def _records(stream: io.BufferedReader, contents: McapContents) -> Iterator[object]:
    """The file's records, with chunks opened; damaged chunks skipped and noted."""
    reader = StreamReader(stream, emit_chunks=True, validate_crcs=True,
                          record_size_limit=MAX_RECORD_BYTES)
    n_chunks = 0
    for record in reader.records:
        if not isinstance(record, Chunk):
            yield record
            continue
        n_chunks += 1
        try:
            yield from _chunk_records(record)
        except _BadChunk as exc:
            t0, t1 = record.message_start_time / 1e9, record.message_end_time / 1e9
            contents.skipped.append(f"skipped damaged chunk {n_chunks} "
                                    f"(log times {t0:.3f}-{t1:.3f} s): it {exc}")


def scan_mcap(path: Path, metadata_name: str) -> McapContents:
    """Read the records of ``path`` in order, within the limits above.

    Raises:
        RecordingError: the file does not start as an MCAP file.
        OSError: the file cannot be read.
    """
    contents = McapContents()
    with open(path, "rb") as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"not an MCAP file: {path}")
        stream.seek(0)
        try:
            for record in _records(stream, contents):
                contents.add(record, metadata_name)
        except RecordLengthLimitExceeded:
            contents.skipped.append(f"stopped at a record that declares more than "
                                    f"{MAX_RECORD_BYTES} bytes")
        except CRCValidationError:
            if not contents.skipped:  # else the skipped chunks explain it
                contents.skipped.append("its data section fails its CRC")
        except Exception:  # noqa: BLE001 - the framing is broken: keep what came before
            pass
    return contents
