"""Chunk-level access to the MCAP files of a bag, tolerant of a writer that was killed.

``scan_chunks`` walks the data section with the ``mcap`` stream reader, one chunk record at a
time, and stops cleanly at the first incomplete record (a killed writer leaves a partial chunk
and no summary).  Each chunk comes with its file offset so that a dataset index can later fetch
one message by ``read_chunk(offset)`` without reading the file again.
"""
from __future__ import annotations

import io
import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

logger = logging.getLogger(__name__)

_RECORD_PREFIX = 1 + 8  # opcode byte + record length (MCAP framing)


class McapFileError(RuntimeError):
    """A file that is not a readable MCAP file (the message names the file)."""


@dataclass
class ChunkMessages:
    offset: int                      # file offset of the Chunk record
    messages: list[Message]


@dataclass
class ScanResult:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    truncated: bool = False          # True: stopped at an incomplete record (killed writer)
    reason: str = ""

    def msgtype(self, channel_id: int) -> str:
        return self.schemas[self.channels[channel_id].schema_id].name


def has_summary(path: Path) -> bool:
    """True when the file ends in a valid footer with a summary section (writer closed it)."""
    try:
        with path.open("rb") as f:
            return make_reader(f).get_summary() is not None
    except (McapError, struct.error, OSError, ValueError, StopIteration):
        return False


def scan_chunks(path: Path, result: ScanResult) -> Iterator[ChunkMessages]:
    """Yield every complete chunk of ``path``; fills ``result`` with schemas/channels/truncation."""
    try:
        f = path.open("rb")
    except OSError as exc:
        raise McapFileError(f"{path}: cannot open ({exc})") from exc
    with f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        records = reader.records
        first = True
        while True:
            offset = f.tell()
            try:
                record = next(records)
            except StopIteration:
                return
            except (McapError, struct.error, CRCValidationError, ValueError, EOFError) as exc:
                if first:
                    raise McapFileError(f"{path}: not an MCAP file ({exc})") from exc
                result.truncated, result.reason = True, f"{type(exc).__name__} at byte {offset}"
                return
            first = False
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except (McapError, CRCValidationError, struct.error, ValueError) as exc:
                    result.truncated, result.reason = True, f"bad chunk at byte {offset}: {exc}"
                    return
                msgs = []
                for rec in inner:
                    if isinstance(rec, Schema):
                        result.schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        result.channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        msgs.append(rec)
                yield ChunkMessages(offset, msgs)
            elif isinstance(record, Schema):
                result.schemas[record.id] = record
            elif isinstance(record, Channel):
                result.channels[record.id] = record
            elif isinstance(record, Message):  # unchunked files
                yield ChunkMessages(-1, [record])
            elif isinstance(record, (DataEnd, Footer)):
                return


def read_chunk(f: io.BufferedReader, offset: int) -> list[Message]:
    """The messages of the chunk whose record starts at ``offset`` in the open file ``f``."""
    f.seek(offset + _RECORD_PREFIX)
    chunk = Chunk.read(ReadDataStream(f))
    return [r for r in breakup_chunk(chunk) if isinstance(r, Message)]
