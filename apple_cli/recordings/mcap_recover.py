"""Recover an MCAP recording whose end is missing: a ``ros2 bag record`` (or any MCAP writer)
stopped by a crash, a pulled cable or a full disk, or a copy cut short.

An MCAP writer puts its summary (the chunk and message indexes) and its footer at the end of
the file when it closes. Without them rosbags refuses the file (``File end magic is
invalid``), although every chunk written before the stop is whole. :func:`recover_mcap` walks
the data section's records from the start, takes the schemas, channels and messages out of
every whole chunk (a chunk whose data fails its CRC ends the recovery) and writes them to a new
MCAP with its summary; message bytes, topics, schemas and stamps are copied as they are. The
records are parsed by the ``mcap`` package; only the walk over the top-level records, which
must stop at the first cut-off one, is ours.

Record layout: the magic ``\\x89MCAP0\\r\\n``, then records of ``opcode`` (uint8), ``length``
(uint64) and ``length`` bytes.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import BinaryIO, Callable, Iterator

from apple_cli.recordings.base import RecordingError
from apple_cli.recordings.ros1_reindex import ReindexReport, open_for_recovery, rosbags_reads

MAGIC = b"\x89MCAP0\r\n"


def _top_records(fh: BinaryIO, size: int) -> Iterator[tuple[int, bytes, int]]:
    """``(opcode, body, end)`` of each whole top-level record from the file position on, with
    the file offset after it; stops at the first record the file does not hold whole."""
    while True:
        head = fh.read(9)
        if len(head) < 9:
            return
        opcode, length = struct.unpack("<BQ", head)
        if length > size:  # garbage where a length should be, or a cut
            return
        body = fh.read(length)
        if len(body) < length:
            return
        yield opcode, body, fh.tell()


def recover_mcap(src: str | Path, dst: str | Path, on_record: Callable[[int], None] | None = None) -> ReindexReport:
    """Write the messages of every whole chunk of an MCAP, closed or not, as a new MCAP.

    Args:
        src: the MCAP to recover (read only).
        dst: the MCAP to write (atomically; zstd chunks, with its summary); must not be ``src``.
        on_record: called with the file position after each top-level record (for a progress
            bar; the file's size is ``src.stat().st_size``).

    Returns:
        A :class:`~apple_cli.recordings.ros1_reindex.ReindexReport`: its ``connections`` are
        the channels written, ``partial_chunk`` is always False (a cut-off chunk is lost whole).

    Raises:
        RecordingError: not an MCAP, or no message to recover.
    """
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Header, Message, Opcode, Schema
    from mcap.stream_reader import breakup_chunk
    from mcap.writer import CompressionType, Writer
    from zstandard import ZstdError

    from apple_cli.fileio import atomic_output

    src, dst, fh = open_for_recovery(src, dst, "recording")
    parsers = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk}
    with fh:
        if fh.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{src}: not an MCAP file (no MCAP magic at its start)")
        size = fh.seek(0, 2)
        fh.seek(len(MAGIC))
        was_indexed = rosbags_reads(src)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        written_schemas: dict[int, int] = {0: 0}  # 0: a channel without a schema
        written_channels: dict[int, int] = {}
        messages = chunks = 0
        good_end = fh.tell()
        with atomic_output(dst, "wb") as out:
            writer = Writer(out, compression=CompressionType.ZSTD)

            def put(record) -> None:
                nonlocal messages
                if isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Message) and record.channel_id in channels:
                    channel = channels[record.channel_id]
                    if channel.schema_id not in written_schemas and channel.schema_id in schemas:
                        s = schemas[channel.schema_id]
                        written_schemas[s.id] = writer.register_schema(s.name, s.encoding, s.data)
                    if channel.schema_id not in written_schemas:
                        return  # its schema record was lost: the message cannot be typed
                    if channel.id not in written_channels:
                        written_channels[channel.id] = writer.register_channel(
                            channel.topic, channel.message_encoding, written_schemas[channel.schema_id],
                            dict(channel.metadata))
                    writer.add_message(written_channels[channel.id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
                    messages += 1

            started = False
            for opcode, body, end in _top_records(fh, size):
                if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    good_end = size  # the data section is whole; the summary after it only repeats it
                    break
                stream = ReadDataStream(io.BytesIO(body))
                try:
                    if opcode == Opcode.MESSAGE:
                        record = Message.read(stream, len(body))
                    elif opcode in parsers:
                        record = parsers[opcode].read(stream)
                    else:
                        record = None  # indexes, statistics, attachments, metadata: not recordings' data
                    inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                except (McapError, ValueError, struct.error, ZstdError, RuntimeError):
                    # a damaged record or chunk (a CRC is a ValueError, lz4 raises RuntimeError): what
                    # follows cannot be trusted, so the recovery ends with what came before
                    break
                if isinstance(record, Header):
                    writer.start(profile=record.profile, library=record.library)
                    started = True
                    continue
                if not started:  # a file without its header record: ROS 2's profile
                    writer.start(profile="ros2", library="apple-suction recover")
                    started = True
                for r in inner:
                    put(r)
                chunks += isinstance(record, Chunk)
                good_end = end
                if on_record is not None:
                    on_record(good_end)
            if not messages:
                raise RecordingError(f"{src}: no whole message to recover")
            writer.finish()
    return ReindexReport(connections=len(written_channels), messages=messages, chunks=chunks, partial_chunk=False,
                         lost_bytes=size - good_end, was_indexed=was_indexed)
