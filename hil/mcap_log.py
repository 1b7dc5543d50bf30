"""The run log: one MCAP file per run, JSON messages described by JSON Schemas.

Every topic carries a JSON Schema (draft 2020-12) so that Foxglove and other
tools can list and plot every field without knowing this code. Each message
holds its own time ``t`` (seconds from the start of the run); the MCAP
log_time and publish_time of the message are the same instant in nanoseconds.

Writing (``McapLog``) sits on the control loop's hot path, so a write is one
dict lookup, one ``orjson.dumps`` and one MCAP append. Reading (``read_run``)
turns a whole file into numpy arrays, one per field, for analysis and plots.

To add a topic, add one entry to ``TOPICS`` (and describe it in
docs/log-schema.md); the writer and reader need no change.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from os import PathLike
from typing import Any

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

# zstd (mcap's default) rather than lz4: on a simulated 25 s run it gave files
# about 40 % smaller for under 1 us more per write. The write that fills a
# chunk pays for compressing and indexing the whole chunk; 64 KiB chunks keep
# that stall around 0.5 ms (1 MiB, mcap's default, stalled a 1 ms tick for
# 5-10 ms) and compress as well.
CHUNK_COMPRESSION = CompressionType.ZSTD
CHUNK_SIZE = 64 * 1024

_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


class LogError(ValueError):
    """A file could not be read as a run log."""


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
}


# --- Writing ----------------------------------------------------------------


class McapLog:
    """Writes one run to an MCAP file.

    Use it as a context manager so the file is finished (summary and index
    written) even when the run ends with an exception::

        with McapLog("run.mcap", metadata={"config": {"yaml": text}}) as log:
            log.write("/crane/command", t, {"t": t, "u_requested": u, "u_applied": u})

    Messages may contain numpy arrays and numpy scalars. orjson serializes
    arrays only when they are C-contiguous with a float64, integer or bool
    dtype (a column slice like ``a[:, 0]`` is not contiguous: copy it first);
    anything else raises ``TypeError``.
    """

    def __init__(
        self,
        path: str | PathLike[str],
        metadata: dict[str, dict[str, str]] | None = None,
    ) -> None:
        self._file = open(path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CHUNK_COMPRESSION)
        self._writer.start(profile="", library="crane-hil")
        # Channels are registered on a topic's first message, so the file lists
        # only the topics this run actually produced.
        self._channel_ids: dict[str, int] = {}
        self._closed = False
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def write(self, topic: str, t: float, message: dict[str, Any]) -> None:
        """Append ``message`` (which already holds ``"t": t``) to ``topic``.

        ``t`` is seconds from the start of the run; it becomes the message's
        log_time and publish_time in nanoseconds.
        """
        if self._closed:
            raise ValueError("cannot write to a closed McapLog")
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            channel_id = self._register(topic)
        stamp = round(t * 1e9)
        data = orjson.dumps(message, option=_ORJSON_OPTIONS)
        self._writer.add_message(channel_id, log_time=stamp, data=data, publish_time=stamp)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record: a name and string-to-string key/values."""
        self._writer.add_metadata(name, data)

    def close(self) -> None:
        """Finish the file (summary and index); calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def _register(self, topic: str) -> int:
        schema = TOPICS.get(topic)
        if schema is None:
            raise ValueError(f"unknown topic {topic!r}; known topics: {sorted(TOPICS)}")
        schema_id = self._writer.register_schema(
            name=schema["title"], encoding="jsonschema", data=orjson.dumps(schema)
        )
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=schema_id
        )
        self._channel_ids[topic] = channel_id
        return channel_id


# --- Reading ----------------------------------------------------------------


@dataclass(frozen=True)
class RunLog:
    """A whole run read back from its log.

    ``columns`` maps topic -> field -> array, exactly as ``series`` returns it.
    """

    metadata: dict[str, dict[str, str]]
    columns: dict[str, dict[str, np.ndarray]]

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


# What mcap and orjson raise on a file that is not (or no longer) a valid log:
# bad magic or records, a seek past the start of a file too short to hold a
# footer, or a payload that is not JSON.
_UNREADABLE = (McapError, OSError, struct.error, orjson.JSONDecodeError)


def read_run(path: str | PathLike[str]) -> RunLog:
    """Read a run log written by ``McapLog``; raise ``LogError`` if it is not one."""
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)
            metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
            messages: dict[str, list[dict]] = {}
            for _, channel, message in reader.iter_messages(log_time_order=True):
                messages.setdefault(channel.topic, []).append(orjson.loads(message.data))
        except _UNREADABLE as error:
            raise LogError(f"{path} is not a readable MCAP run log: {error}") from error
    columns = {topic: _to_columns(topic_messages) for topic, topic_messages in messages.items()}
    return RunLog(metadata=metadata, columns=columns)


def _flatten(message: dict, prefix: str = "") -> dict[str, Any]:
    flat = {}
    for key, value in message.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat


def _to_columns(messages: list[dict]) -> dict[str, np.ndarray]:
    rows = [_flatten(message) for message in messages]
    return {field: np.asarray([row[field] for row in rows]) for field in rows[0]}
