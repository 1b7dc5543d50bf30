"""The run log: one MCAP file per run, JSON messages described by JSON Schemas.

Every topic carries a JSON Schema (draft 2020-12) so that Foxglove and other
tools can list and plot every field without knowing this code. Each message
holds its own time ``t`` (seconds from the start of the run); the MCAP
log_time and publish_time of the message are the same instant in nanoseconds.

Writing (``McapLog``) is split in two so that the control loop never waits
for the disk, nor for the interpreter lock: ``write``, on the loop's thread,
only serializes the message and appends the bytes to a bounded buffer that
goes down a pipe to a writer process, which appends them to the file. Reading
(``read_run``) turns a whole file into numpy arrays, one per field, for
analysis and plots; it also reads a file cut short by a crash, up to its last
complete chunk.

To add a topic, add one entry to ``TOPICS`` (and describe it in
docs/log-schema.md); the writer and reader need no change.
"""

from __future__ import annotations

import os
import select
import signal
import struct
import subprocess
import sys
import zlib
from collections import Counter
from dataclasses import dataclass
from os import PathLike
from typing import Any, BinaryIO, Literal

import numpy as np
import orjson
import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

# zstd (mcap's default) rather than lz4: on a simulated 25 s run it gave files
# about 40 % smaller for under 1 us more per write. The write that fills a
# chunk pays for compressing and indexing the whole chunk; 64 KiB chunks keep
# that stall around 0.5 ms (1 MiB, mcap's default, stalled a 1 ms tick for
# 5-10 ms) and compress as well.
#
# Chunk size is also what a crash of the writer can lose: it flushes the file
# after every record, so each chunk reaches the OS the moment mcap emits it,
# and a killed writer leaves every completed chunk readable; only the open
# chunk (at most 64 KiB of messages) is lost. (Opening the file with
# buffering=0 would not do this: mcap wraps an unbuffered file in a buffer of
# its own, which only mcap can flush.) When the loop's process is killed, the
# writer sees its pipe close and finishes the file. The OS still holds the
# data in its page cache: a power cut can lose more.
CHUNK_COMPRESSION = CompressionType.ZSTD
CHUNK_SIZE = 64 * 1024

# Bytes that may wait for the writer process, in the pipe (1 MiB where Linux
# allows it) and in the caller's buffer: some 4 s of a 1 kHz loop writing 7
# topics a tick, to ride out a disk stall without dropping.
BUFFER_SIZE = 8 * 1024 * 1024
# The caller hands its buffer to the pipe once it holds this much: one system
# call every few ticks rather than one per message.
_HAND_OVER = 16 * 1024
_PIPE_SIZE = 1024 * 1024

_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


class LogError(ValueError):
    """A run log could not be written, or a file could not be read as one."""


# --- JSON Schema building blocks -------------------------------------------
# "unit" is not a JSON Schema keyword; the 2020-12 dialect keeps unknown
# keywords as annotations, so it documents the unit without affecting
# validation.


def _annotated(schema: dict, title: str, description: str, unit: str | None) -> dict:
    schema = {"title": title, "description": description, **schema}
    if unit is not None:
        schema["unit"] = unit
    return schema


def _number(title: str, description: str, unit: str | None = None) -> dict:
    return _annotated({"type": "number"}, title, description, unit)


def _integer(title: str, description: str, unit: str | None = None) -> dict:
    return _annotated({"type": "integer"}, title, description, unit)


def _boolean(title: str, description: str) -> dict:
    return _annotated({"type": "boolean"}, title, description, None)


def _string(title: str, description: str) -> dict:
    return _annotated({"type": "string"}, title, description, None)


def _tuple(title: str, description: str, elements: list[dict]) -> dict:
    """A fixed-length array whose elements each have their own meaning and unit."""
    schema = {
        "type": "array",
        "prefixItems": elements,
        "items": False,
        "minItems": len(elements),
        "maxItems": len(elements),
    }
    return _annotated(schema, title, description, None)


def _matrix(title: str, description: str, rows: int, columns: int) -> dict:
    row = {
        "type": "array",
        "items": {"type": "number"},
        "minItems": columns,
        "maxItems": columns,
    }
    schema = {"type": "array", "items": row, "minItems": rows, "maxItems": rows}
    return _annotated(schema, f"{title} ({rows}x{columns})", description, None)


def _object(title: str, description: str, properties: dict[str, dict]) -> dict:
    """An object whose listed properties are all required and the only ones allowed."""
    schema = {
        "type": "object",
        "properties": properties,
        "required": list(properties),
        "additionalProperties": False,
    }
    return _annotated(schema, title, description, None)


def _topic(title: str, description: str, **fields: dict) -> dict:
    """A topic's message schema: the time ``t`` followed by the given fields."""
    time = _number("t", "Time since the start of the run.", "s")
    schema = _object(title, description, {"t": time, **fields})
    return {"$schema": JSON_SCHEMA_DIALECT, **schema}


# --- The crane's state, reference and input vectors -------------------------

# (name, meaning, unit) of each element of the 8-element state vector x.
STATE_ELEMENTS = (
    ("x1", "trolley position", "m"),
    ("x2", "trolley rate", "m/s"),
    ("x3", "in-plane swing angle beta", "rad"),
    ("x4", "in-plane swing rate", "rad/s"),
    ("x5", "slew angle theta", "rad"),
    ("x6", "slew rate", "rad/s"),
    ("x7", "out-of-plane swing angle alpha", "rad"),
    ("x8", "out-of-plane swing rate", "rad/s"),
)


def _state(title: str, description: str, meaning_prefix: str = "") -> dict:
    """An 8-element state vector, each element titled x1..x8 with its unit."""
    elements = [
        _number(name, f"{meaning_prefix}{meaning}", unit)
        for name, meaning, unit in STATE_ELEMENTS
    ]
    return _tuple(title, description, elements)


_REFERENCE_ACCELERATIONS = _tuple(
    "xdd_d",
    "Second time derivatives of the four position references x1, x3, x5, x7.",
    [
        _number("xdd_d1", "reference trolley acceleration", "m/s^2"),
        _number("xdd_d3", "reference in-plane swing acceleration", "rad/s^2"),
        _number("xdd_d5", "reference slew acceleration", "rad/s^2"),
        _number("xdd_d7", "reference out-of-plane swing acceleration", "rad/s^2"),
    ],
)


def _voltages(title: str, description: str) -> dict:
    return _tuple(
        title,
        description,
        [
            _number("u1", "trolley motor voltage", "V"),
            _number("u2", "slew motor voltage", "V"),
        ],
    )


_ENCODERS = {
    "trolley": "trolley position encoder",
    "slew": "slew angle encoder",
    "cable": "hoist cable length encoder",
    "swing_in_plane": "in-plane swing angle (beta) encoder",
    "swing_out_of_plane": "out-of-plane swing angle (alpha) encoder",
}

_LIMIT_SWITCHES = {
    "trolley_min": "the trolley is at its inner end of travel",
    "trolley_max": "the trolley is at its outer end of travel",
    "slew_min": "the slew is at its negative end of travel",
    "slew_max": "the slew is at its positive end of travel",
}

# The events the safety layer and the loop report on /crane/safety. The schema
# lists them as examples, not as an enum, so that a new kind of event does not
# make older logs or newer code invalid.
SAFETY_EVENTS = (
    "voltage_clamped",
    "slew_rate_limited",
    "limit_switch_block",
    "soft_limit_block",
    "swing_trip",
    "stale_measurement",
    "sensor_fault",
    "controller_fault",
    "driver_fault",
    "loop_gap",
    "runtime_fault",
    "stop_requested",
)


TOPICS: dict[str, dict] = {
    "/plant/truth": _topic(
        "Plant truth",
        "Ground-truth state of the simulated plant (not available on hardware).",
        x=_state("x", "True state vector."),
    ),
    "/crane/measurement": _topic(
        "Crane measurement",
        "What the controller sees: raw encoder counts, the state built from "
        "them and the limit switches.",
        counts=_object(
            "counts",
            "Raw encoder readings.",
            {
                name: _integer(name, f"Raw {encoder} reading.", "counts")
                for name, encoder in _ENCODERS.items()
            },
        ),
        x=_state(
            "x",
            "Measured state: positions from the encoders, velocities estimated "
            "by a filtered differentiator.",
            "measured ",
        ),
        limit_switches=_object(
            "limit_switches",
            "End-of-travel switches.",
            {
                name: _boolean(name, f"True while {meaning}.")
                for name, meaning in _LIMIT_SWITCHES.items()
            },
        ),
    ),
    "/crane/reference": _topic(
        "Crane reference",
        "Desired trajectory the controller tracks.",
        x_d=_state("x_d", "Desired state vector.", "desired "),
        xdd_d=_REFERENCE_ACCELERATIONS,
    ),
    "/crane/command": _topic(
        "Crane command",
        "Motor voltages before and after the safety layer.",
        u_requested=_voltages("u_requested", "Voltages requested by the controller."),
        u_applied=_voltages(
            "u_applied", "Voltages sent to the motors, after the safety layer."
        ),
    ),
    "/controller/adaptation": _topic(
        "Controller adaptation",
        "Internal state of the adaptive fuzzy controller's adaptation laws.",
        norm_theta_f=_number(
            "norm_theta_f", "Euclidean norm of the fuzzy parameter estimate theta_f."
        ),
        norm_theta_g=_number(
            "norm_theta_g", "Euclidean norm of the fuzzy parameter estimate theta_g."
        ),
        vartheta=_matrix("vartheta", "Adaptive robust-term gain matrix.", 4, 4),
        G_hat=_matrix("G_hat", "Estimated input-gain matrix G(x).", 4, 2),
    ),
    "/crane/timing": _topic(
        "Loop timing",
        "How punctual each tick was and how long its phases took; one message per tick.",
        dt_s=_number("dt_s", "Measured time since the previous tick.", "s"),
        lateness_s=_number(
            "lateness_s", "How late the tick started after its deadline.", "s"
        ),
        read_s=_number("read_s", "Duration of the driver read.", "s"),
        update_s=_number(
            "update_s",
            "Duration of sensing, reference, controller and safety layer.",
            "s",
        ),
        write_s=_number("write_s", "Duration of the driver write.", "s"),
        total_s=_number("total_s", "Duration of the whole tick.", "s"),
        missed_ticks=_integer(
            "missed_ticks",
            "Deadlines missed just before this tick; those ticks were skipped, "
            "not caught up.",
        ),
    ),
    "/crane/safety": _topic(
        "Safety event",
        "Something the safety layer or the loop did or detected. One message "
        "per event, not per tick: the topic is sparse.",
        event={
            **_string("event", "What happened, as a short name."),
            "examples": list(SAFETY_EVENTS),
        },
        detail=_string("detail", "The specifics, for people: axis, values, limits."),
        fault=_boolean("fault", "True when the event stopped the run."),
    ),
}


# --- Writing ----------------------------------------------------------------

# How the caller frames records for the writer process, on its stdin:
# kind (u8), topic index or 0 (u8), t (f64), payload length (u32), payload.
_FRAME = struct.Struct("<BBdI")
_MESSAGE, _METADATA, _DROPS = 0, 1, 2
# The writer process says it has the file open with one byte on its stdout.
_WRITER_READY = b"R"
_WRITER_START_TIMEOUT_S = 60.0
_TOPIC_NAMES = tuple(sorted(TOPICS))
_TOPIC_INDEX = {name: index for index, name in enumerate(_TOPIC_NAMES)}


def _checked_metadata(name: str, data: dict[str, str]) -> dict[str, str]:
    """A copy of ``data``, refused here if mcap could not write it."""
    if not all(isinstance(item, str) for pair in data.items() for item in pair):
        raise TypeError(f"metadata {name!r}: keys and values must be strings: {data!r}")
    return dict(data)


class _FileWriter:
    """The MCAP file itself: header, channels on first use, messages, metadata, summary."""

    def __init__(self, path: str | PathLike[str]):
        self._file = open(path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CHUNK_COMPRESSION)
        self._writer.start(profile="", library="crane-hil")
        self._file.flush()
        # Channels are registered on a topic's first message, so the file lists
        # only the topics this run actually produced.
        self._channel_ids: dict[str, int] = {}
        self.written = 0

    def message(self, topic: str, t: float, data: bytes) -> None:
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            channel_id = self._register(topic)
        stamp = round(t * 1e9)
        self._writer.add_message(channel_id, log_time=stamp, data=data, publish_time=stamp)
        self.written += 1
        # Hands a chunk to the OS as soon as mcap emits one (see CHUNK_SIZE);
        # with nothing new in the buffer it costs little.
        self._file.flush()

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)
        self._file.flush()

    def finish(self, dropped: Counter) -> None:
        """Add ``log_stats`` (messages written and dropped, in all and per topic), close."""
        stats = {"messages": str(self.written), "dropped": str(sum(dropped.values()))}
        for topic, count in sorted(dropped.items()):
            stats[f"dropped {topic}"] = str(count)
        self._writer.add_metadata("log_stats", stats)
        self._writer.finish()
        self._file.close()

    def _register(self, topic: str) -> int:
        schema = TOPICS[topic]
        schema_id = self._writer.register_schema(
            name=schema["title"], encoding="jsonschema", data=orjson.dumps(schema)
        )
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=schema_id
        )
        self._channel_ids[topic] = channel_id
        return channel_id


class McapLog:
    """Writes one run to an MCAP file without making the caller wait for the disk.

    Use it as a context manager so the file is finished (summary and index
    written) even when the run ends with an exception::

        with McapLog("run.mcap", metadata={"config": {"yaml": text}}) as log:
            log.write("/crane/command", t, {"t": t, "u_requested": u, "u_applied": u})

    ``write`` runs on the caller's (the control loop's) thread and does as
    little as it can: it serializes the message to JSON, which also copies any
    numpy buffer the loop overwrites on its next tick, and appends the bytes to
    a buffer that a non-blocking pipe carries to a writer process
    (``python -m hil.mcap_log``). A process, not a thread: a writer thread
    would hold the interpreter lock for the mcap library's Python code, and the
    loop would wait for it. When the pipe and the buffer are full (the disk has
    stalled for seconds) ``write`` drops the message and counts it
    (``dropped``, ``dropped_by_topic``) rather than stall the loop; the file's
    metadata record ``log_stats`` holds the counts.

    A caller with no deadline, such as a lockstep simulation or a script
    converting data, should pass ``when_full="wait"``: ``write`` then waits for
    the pipe when the buffer is full and loses nothing, and the writer process
    still works in parallel with the caller.

    If the writer process fails (a full disk, say), every later ``write`` is a
    cheap drop and ``close`` raises ``LogError`` with the writer's error.

    Messages may contain numpy arrays and numpy scalars. orjson serializes
    arrays only when they are C-contiguous with a float64, integer or bool
    dtype (a column slice like ``a[:, 0]`` is not contiguous: copy it first);
    anything else raises ``TypeError``.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        metadata: dict[str, dict[str, str]] | None = None,
        *,
        when_full: Literal["drop", "wait"] = "drop",
        buffer_size: int = BUFFER_SIZE,
    ) -> None:
        if when_full not in ("drop", "wait"):
            raise ValueError(f"when_full must be 'drop' or 'wait', not {when_full!r}")
        records = {name: _checked_metadata(name, data) for name, data in (metadata or {}).items()}
        self._destination = path
        self._buffer_size = buffer_size
        self._dropped: Counter[str] = Counter()
        self._error: str | None = None  # why the writer process stopped early
        self._closed = False
        self._pending = bytearray()
        self._drop_when_full = when_full == "drop"
        self._process = subprocess.Popen(
            [sys.executable, "-m", "hil.mcap_log", os.fspath(path)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            start_new_session=True)
        self._await_writer()
        self._pipe = self._process.stdin.fileno()
        os.set_blocking(self._pipe, not self._drop_when_full)
        _grow_pipe(self._pipe)
        for name, data in records.items():
            self.add_metadata(name, data)

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        """Log ``message`` (which already holds ``"t": t``) on ``topic``; never waits for the
        disk unless the log was made with ``when_full="wait"``.

        ``t`` is seconds from the start of the run; it becomes the message's
        log_time and publish_time in nanoseconds. An unknown topic or a closed
        log raises ``ValueError`` here, in the caller.
        """
        self._check_open()
        index = _TOPIC_INDEX.get(topic)
        if index is None:
            raise ValueError(f"unknown topic {topic!r}; known topics: {sorted(TOPICS)}")
        data = orjson.dumps(message, option=_ORJSON_OPTIONS)
        if self._error is not None or (self._drop_when_full
                                       and len(self._pending) + len(data) > self._buffer_size):
            self._dropped[topic] += 1
            return
        self._pending += _FRAME.pack(_MESSAGE, index, t, len(data))
        self._pending += data
        if len(self._pending) >= _HAND_OVER:
            self._hand_over()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record: a name and string-to-string key/values (never dropped)."""
        self._check_open()
        data = _checked_metadata(name, data)
        self._send(_METADATA, 0, orjson.dumps({"name": name, "data": data}))

    def keep_writer_on(self, cpus: set[int]) -> None:
        """Run the writer process only on these CPUs (so it never competes with a loop pinned
        to another)."""
        os.sched_setaffinity(self._process.pid, cpus)

    @property
    def dropped(self) -> int:
        """How many messages ``write`` has dropped: the buffer was full, or the writer had failed."""
        return sum(self._dropped.values())

    @property
    def dropped_by_topic(self) -> dict[str, int]:
        """``dropped``, per topic; topics with no drops are absent."""
        return dict(self._dropped)

    def close(self) -> int:
        """Write what is buffered, add ``log_stats``, finish the file; return ``dropped``.

        Raises ``LogError`` if the file could not be written. Calling it again
        does nothing but return ``dropped``.
        """
        if self._closed:
            return self.dropped
        self._closed = True
        self._send(_DROPS, 0, orjson.dumps(dict(self._dropped)))
        os.set_blocking(self._pipe, True)
        try:
            self._hand_over()
            self._process.stdin.close()
        except OSError as error:
            self._error = self._error or repr(error)
        self._raise_if_writer_failed()
        return self.dropped

    def _await_writer(self) -> None:
        """Wait until the writer process has started and written the file's header, so that
        its start-up (an interpreter and its imports) is over before the caller's first tick and
        a file that cannot be written is refused here, before anything runs."""
        ready, _, _ = select.select([self._process.stdout], [], [], _WRITER_START_TIMEOUT_S)
        signal_byte = self._process.stdout.read(1) if ready else b""
        self._process.stdout.close()
        if signal_byte == _WRITER_READY:
            return
        self._closed = True
        if not ready:
            self._process.kill()
            self._error = f"the writer process did not start in {_WRITER_START_TIMEOUT_S:g} s"
        self._process.stdin.close()
        self._raise_if_writer_failed()
        raise LogError(f"could not write the run log {self._destination}: "
                       "the writer process ended before it opened the file")

    def _raise_if_writer_failed(self) -> None:
        """Wait for the writer process to end; raise LogError with its last word if it failed."""
        stderr = self._process.stderr.read()
        self._process.stderr.close()
        if self._process.wait() != 0:
            reason = stderr.decode(errors="replace").strip().splitlines()
            raise LogError(f"could not write the run log {self._destination}: "
                           f"{reason[-1] if reason else self._error or 'writer process failed'}")

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("cannot write to a closed McapLog")

    def _send(self, kind: int, index: int, payload: bytes) -> None:
        """Queue a record that must not be dropped (metadata, the drop counts)."""
        self._pending += _FRAME.pack(kind, index, 0.0, len(payload))
        self._pending += payload
        self._hand_over()

    def _hand_over(self) -> None:
        """Move as much of the buffer into the pipe as it takes now (all of it, once blocking)."""
        if self._error is not None:
            self._pending.clear()
            return
        while self._pending:
            try:
                sent = os.write(self._pipe, self._pending)
            except BlockingIOError:
                return
            except BrokenPipeError:  # the writer process has died; close() says why
                self._error = "the writer process stopped"
                self._pending.clear()
                return
            del self._pending[:sent]


def _grow_pipe(fd: int) -> None:
    """Ask Linux for a 1 MiB pipe (the default 64 KiB is a tenth of a second of log)."""
    try:
        import fcntl

        fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), _PIPE_SIZE)
    except OSError:
        pass  # the limit in /proc/sys/fs/pipe-max-size may be lower: the buffer still holds


def _writer_process(path: str) -> None:
    """``python -m hil.mcap_log PATH``: read framed records from stdin until it closes, write
    them to PATH, finish the file. Signals are ignored: the pipe closing is the only stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    writer = _FileWriter(path)
    sys.stdout.buffer.write(_WRITER_READY)
    sys.stdout.buffer.close()
    dropped: Counter[str] = Counter()
    stream = sys.stdin.buffer
    while header := stream.read(_FRAME.size):
        if len(header) < _FRAME.size:
            break  # the caller died mid-record: finish with what came whole
        kind, index, t, length = _FRAME.unpack(header)
        payload = stream.read(length)
        if len(payload) < length:
            break
        if kind == _MESSAGE:
            writer.message(_TOPIC_NAMES[index], t, payload)
        elif kind == _METADATA:
            record = orjson.loads(payload)
            writer.metadata(record["name"], record["data"])
        else:
            dropped.update(orjson.loads(payload))
    writer.finish(dropped)


# --- Reading ----------------------------------------------------------------


@dataclass(frozen=True)
class RunLog:
    """A whole run read back from its log.

    ``columns`` maps topic -> field -> array, exactly as ``series`` returns it.
    ``complete`` is False when the file ends before its footer, as it does when
    the writing process was killed: the run log then holds the messages of
    every complete chunk, and no ``log_stats``.
    """

    metadata: dict[str, dict[str, str]]
    columns: dict[str, dict[str, np.ndarray]]
    complete: bool

    @property
    def topics(self) -> set[str]:
        """The topics that have at least one message."""
        return set(self.columns)

    def series(self, topic: str) -> dict[str, np.ndarray]:
        """One array per field of ``topic``, over all its messages in log-time order.

        Numbers give shape (n,), arrays (n, k) or (n, rows, columns); nested
        objects are flattened with dots ("counts.trolley"); booleans give bool
        arrays.
        """
        try:
            return self.columns[topic]
        except KeyError:
            raise KeyError(
                f"the log has no messages on topic {topic!r}; it has {sorted(self.topics)}"
            ) from None


# What reading a record raises when the end of the file cuts it off (or it is
# damaged): a read past the end, a fixed-size field cut short, a string cut
# inside a UTF-8 sequence, a chunk that fails its CRC or does not decompress.
_CUT_OFF = (McapError, struct.error, UnicodeDecodeError, CRCValidationError, zstandard.ZstdError)


def read_run(path: str | PathLike[str]) -> RunLog:
    """Read a run log written by ``McapLog``; raise ``LogError`` if it is not one.

    The file is read front to back rather than through its index, so that a
    log whose writer was killed (no summary, no footer, perhaps half a record
    at the end) still gives every message of its complete chunks.
    """
    with open(path, "rb") as stream:
        metadata, messages, complete = _read_records(stream, path)
    by_topic: dict[str, list[bytes]] = {}
    for topic, data in messages:
        by_topic.setdefault(topic, []).append(data)
    try:  # each topic's messages as one JSON array: one parse, not one per message
        decoded = {topic: orjson.loads(b"[" + b",".join(data) + b"]")
                   for topic, data in by_topic.items()}
    except orjson.JSONDecodeError as error:
        raise LogError(f"{path} is not a run log: a message is not JSON: {error}") from error
    columns = {topic: _to_columns(topic_messages) for topic, topic_messages in decoded.items()}
    return RunLog(metadata=metadata, columns=columns, complete=complete)


def _read_records(
    stream: BinaryIO, path: str | PathLike[str]
) -> tuple[dict[str, dict[str, str]], list[tuple[str, bytes]], bool]:
    """The metadata records, every message as (topic, data) in log-time order, and
    whether the file reached its footer.

    Reading stops at the first record that cannot be read: in a log, that is
    where the file was cut off. A file that fails before its header is not MCAP.
    """
    metadata: dict[str, dict[str, str]] = {}
    topics: dict[int, str] = {}  # by channel id
    messages: list[tuple[int, int, bytes]] = []  # (log_time, channel id, data)
    header_seen = complete = False
    try:
        for record in StreamReader(stream, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Header):
                header_seen = True
            elif isinstance(record, Chunk):
                _read_chunk(record, topics, messages)
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                messages.append((record.log_time, record.channel_id, record.data))
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                complete = True
    except _CUT_OFF as error:
        if not header_seen:
            raise LogError(f"{path} is not a readable MCAP run log: {error!r}") from error
    messages.sort(key=lambda message: message[0])  # stable: ties keep file order
    return metadata, [(topics[channel_id], data) for _, channel_id, data in messages], complete


# A record's opcode and length; a Message record's channel id, sequence, log and publish time.
_RECORD_START = struct.Struct("<BQ")
_MESSAGE_START = struct.Struct("<HIQQ")
_CHANNEL_START = struct.Struct("<HHI")  # id, schema id, topic length


def _read_chunk(chunk: Chunk, topics: dict[int, str], messages: list) -> None:
    """The Channel and Message records of a zstd chunk (as McapLog writes them), parsed straight
    from the decompressed bytes: mcap's reader makes an object of each record and reads every
    field through a stream, which took most of the time of reading a log back. Chunks
    compressed otherwise go through mcap's reader.
    """
    if chunk.compression != "zstd":
        for record in breakup_chunk(chunk, validate_crc=True):
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                messages.append((record.log_time, record.channel_id, record.data))
        return
    data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
    offset, end = 0, len(data)
    while offset < end:
        opcode, length = _RECORD_START.unpack_from(data, offset)
        body = offset + _RECORD_START.size
        if opcode == Opcode.MESSAGE:
            channel_id, _, log_time, _ = _MESSAGE_START.unpack_from(data, body)
            messages.append((log_time, channel_id, data[body + _MESSAGE_START.size:body + length]))
        elif opcode == Opcode.CHANNEL:
            channel_id, _, topic_length = _CHANNEL_START.unpack_from(data, body)
            start = body + _CHANNEL_START.size
            topics[channel_id] = data[start:start + topic_length].decode()
        offset = body + length


def _to_columns(messages: list[dict]) -> dict[str, np.ndarray]:
    """One array per field over the messages; a nested object gives one per member, named with
    a dot ("counts.trolley")."""
    columns = {}
    for key, value in messages[0].items():
        values = [message[key] for message in messages]
        if isinstance(value, dict):
            for member, column in _to_columns(values).items():
                columns[f"{key}.{member}"] = column
        else:
            columns[key] = np.asarray(values)
    return columns


if __name__ == "__main__":
    try:
        _writer_process(sys.argv[1])
    except OSError as error:  # the caller's LogError quotes this last line of stderr
        sys.exit(error.strerror or str(error))
