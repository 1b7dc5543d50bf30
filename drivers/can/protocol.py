"""The CAN protocol between the runtime (node CONTROLLER) and the crane (node CRANE).

Both ends use this module: the runtime, and the crane's side (the rig's drive and encoder nodes
or this project's emulator). `configs/crane.dbc` is the one source of frame IDs, layouts,
scaling, ranges and value names; this module adds what a DBC file cannot say: the checksum, the
rolling counters and the E2E state machine, what a receiver does with a bad frame, and how the
two encoder frames of one sample pair up. docs/can-protocol.md describes the same for firmware
authors, with what each check guarantees and what it does not.

Every frame has its checksum in byte 0 and a rolling counter right after it, the places
AUTOSAR's E2E profiles 1 and 2 use: 4 bits in most frames; in the encoder frames the sample's
sequence is the counter (16 bits in EncoderA, its low 8 bits in EncoderB, whose checksum covers
the high 8).

The frames are packed and unpacked by codecs compiled from the DBC once at import
(`MessageCodec`: shifts and masks on one integer per frame), not through cantools per frame: the
runtime encodes and checks three frames every millisecond. Tests hold the codecs to cantools'
own encoding of the same DBC.

`python -m drivers.can.protocol --bus-load` prints the bus load of the DBC's cyclic frames.
"""
from __future__ import annotations

import argparse
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import can
import cantools
from cantools.database.can import Database, Message

from drivers.base import ENCODER_CHANNELS, LIMIT_SWITCHES

DBC_PATH = Path(__file__).resolve().parents[2] / "configs" / "crane.dbc"

ENCODER_MESSAGES = ("EncoderA", "EncoderB")  # the two halves of one encoder sample
SEQUENCE_MODULUS = 2**16  # EncoderA's sample sequence; EncoderB carries its low 8 bits
COUNTER_SIGNALS = ("counter", "sequence")  # the signal that is a message's rolling counter

# The E2E state machine of a cyclic message's stream (AUTOSAR E2E_SM, reduced): a stream is
# trusted ("valid") after this many consecutive in-sequence frames, at the start ("init") and
# again after any counter error ("invalid").
E2E_MIN_OK = 3
# Encoder samples a valid stream may skip at once and still be taken (frames lost, or ticks a late
# crane clock skipped; not an error): less than half of EncoderB's 8-bit sequence, so that a step
# forward is never taken for one back. The runtime bounds a sample's jump in time besides.
MAX_LOST_SAMPLES = 127

# CRC-8 SAE J1850 (the CRC of AUTOSAR E2E profiles 1 and 2): polynomial x^8 + x^4 + x^3 + x^2 + 1,
# register preset to 0xFF, bits shifted in most significant first, result XORed with 0xFF.
CRC8_POLYNOMIAL = 0x1D
CRC8_INITIAL = 0xFF
CRC8_FINAL_XOR = 0xFF

# What a FrameChecker counts; each kind is ignored, never decoded.
ERROR_KINDS = (
    "error_frame",  # a bus error reported by the CAN controller
    "remote_frame",  # the protocol has no remote requests
    "unknown_id",  # not a standard-ID message of the DBC
    "wrong_length",  # a known ID with another data length than the DBC's
    "bad_checksum",
    "repeated_counter",  # the same counter as the message's previous frame: a stale repeat
    "skipped_counter",  # a jump the counter cannot have made: lost frames, a restart, replayed traffic
    "stream_invalid",  # in sequence, but its stream is not trusted again yet (E2E state invalid)
    "out_of_range",  # a value outside its signal's range in the DBC
    "undefined_value",  # an enum signal whose value has no name in the DBC's value table
)


class EncodeError(cantools.database.EncodeError, ValueError):
    """A value a frame cannot carry: outside its signal's range, not finite, no such name."""


def load_database(path: str | Path = DBC_PATH) -> Database:
    """The protocol's DBC file, parsed (strict: overlapping signals are an error)."""
    database = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    assert isinstance(database, Database), "a DBC file parses into a CAN database"
    return database


DATABASE = load_database()


# --- checksum -----------------------------------------------------------------------------------


def _crc8_of_each_byte() -> list[int]:
    """The bitwise CRC-8 register step for all 256 byte values, so `checksum` does a lookup a byte."""
    table = []
    for byte in range(256):
        register = byte
        for _ in range(8):
            carry = register & 0x80
            register = (register << 1) & 0xFF
            if carry:
                register ^= CRC8_POLYNOMIAL
        table.append(register)
    return table


_CRC8_STEP = _crc8_of_each_byte()


def checksum(payload_without_checksum: bytes | bytearray, frame_id: int, sequence_high: int | None = None) -> int:
    """CRC-8 SAE J1850 over the frame ID and the payload bytes after the checksum byte.

    The data ID is the 11-bit frame ID as two bytes, low byte first (as E2E profile 1 with both
    ID bytes), so a payload sent under the wrong ID fails the check. EncoderB's data ID also
    holds `sequence_high`, the high byte of its sample's 16-bit sequence, which the frame does
    not carry (it has room for the low byte only): the receiver takes it from the EncoderA just
    before, so an EncoderB pairs only with the EncoderA of its own sample, not with another
    whose sequence shares its low byte (a replay's, 256 samples earlier or later). For each
    byte b of [id & 0xFF, id >> 8, (sequence_high,) payload[1], ..., payload[DLC-1]]: register
    ^= b, then 8 times: shift left one bit, XOR 0x1D if a 1 fell out. The register starts at
    0xFF; the checksum is the register XOR 0xFF at the end.
    """
    step = _CRC8_STEP
    register = step[step[CRC8_INITIAL ^ (frame_id & 0xFF)] ^ (frame_id >> 8)]
    if sequence_high is not None:
        register = step[register ^ sequence_high]
    for byte in payload_without_checksum:
        register = step[register ^ byte]
    return register ^ CRC8_FINAL_XOR


# --- codecs compiled from the DBC ---------------------------------------------------------------


class SignalLayout(NamedTuple):
    """How one signal sits in a frame: bits, sign, scaling, raw range, value names."""

    name: str
    start: int
    mask: int
    sign_bit: int  # 0 for an unsigned signal
    scale: float
    offset: float
    integral: bool  # scale 1, offset 0: the physical value is the raw integer
    raw_min: int
    raw_max: int
    choices: dict[int, str] | None
    codes: dict[str, int] | None  # a choice's name -> its code


class MessageCodec:
    """One DBC message's frames packed and unpacked with shifts and masks on one integer.

    Little-endian (Intel) signals only, as the protocol has. The physical value of a signal is
    raw x scale + offset (the raw integer itself where scale is 1 and offset 0), as cantools
    decodes it; a value outside the signal's [minimum, maximum] is refused on encoding
    (EncodeError) and reported by `out_of_range` on decoding.
    """

    def __init__(self, message: Message):
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.cyclic = bool(message.cycle_time)
        fields = []
        for signal in message.signals:
            if signal.byte_order != "little_endian":
                raise ValueError(f"{message.name}.{signal.name}: only little-endian signals are supported")
            scale, offset = float(signal.scale), float(signal.offset)
            integral = scale == 1 and offset == 0
            low = -(1 << (signal.length - 1)) if signal.is_signed else 0
            high = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
            raw_min = max(low, math.ceil(round((signal.minimum - offset) / scale, 9))) \
                if signal.minimum is not None else low
            raw_max = min(high, math.floor(round((signal.maximum - offset) / scale, 9))) \
                if signal.maximum is not None else high
            choices = {int(code): str(name) for code, name in signal.choices.items()} if signal.choices else None
            fields.append(SignalLayout(signal.name, signal.start, (1 << signal.length) - 1,
                                 (1 << (signal.length - 1)) if signal.is_signed else 0, scale, offset,
                                 integral, raw_min, raw_max, choices,
                                 {name: code for code, name in choices.items()} if choices else None))
        self.fields = {field.name: field for field in fields}  # by signal name, in the DBC's order
        # The layouts as plain tuples, unpacked in the per-frame loops: a NamedTuple's fields cost
        # an attribute lookup each, and a frame has up to 40 of them.
        self._unpacking = tuple((f.name, f.start, f.mask, f.sign_bit, f.raw_min, f.raw_max, f.choices,
                                 f.integral, f.scale, f.offset) for f in fields)
        counter = next((self.fields[name] for name in COUNTER_SIGNALS if name in self.fields), None)
        if counter is None:
            raise ValueError(f"{message.name} has no counter signal")
        self.counter_signal = counter.name
        self.counter_start = counter.start
        self.counter_mask = counter.mask
        self.counter_modulus = counter.mask + 1
        # A sample sequence narrower than the sample's own (EncoderB's low byte): its checksum
        # covers the sequence's high byte too (see `checksum`).
        self.sequence_high_in_checksum = counter.name == "sequence" and self.counter_modulus < SEQUENCE_MODULUS
        # What encode scales: every signal but the checksum and the counter.
        self._packing = tuple((f.name, f.start, f.mask, f.integral, f.scale, f.offset, f.raw_min, f.raw_max, f.codes)
                              for f in fields if f.name not in ("checksum", counter.name))

    def encode(self, values: dict[str, Any]) -> bytearray:
        """The frame's bytes for `values` (physical; enum names or codes), the checksum filled in.

        The counter may be free-running: the frame carries it modulo its width (and EncoderB's
        checksum the high byte of its 16 bits). Every signal but the checksum must be given.
        """
        counter = values[self.counter_signal]
        word = (counter & self.counter_mask) << self.counter_start
        for name, start, mask, integral, scale, offset, raw_min, raw_max, codes in self._packing:
            value = values[name]
            if isinstance(value, str):
                if codes is None or value not in codes:
                    raise self._refusal(name, f"no value named {value!r}")
                raw = codes[value]
            elif integral:
                if isinstance(value, float) and not value.is_integer():
                    raise self._refusal(name, f"{value!r} is not a whole number")
                raw = int(value)
            else:
                if not math.isfinite(value):
                    raise self._refusal(name, f"{value!r} is not a finite number")
                raw = round((value - offset) / scale)
            if not raw_min <= raw <= raw_max:
                raise self._refusal(name, f"{value!r} is outside its range {raw_min * scale + offset:g}.."
                                          f"{raw_max * scale + offset:g}")
            word |= (raw & mask) << start
        data = bytearray(word.to_bytes(self.length, "little"))
        sequence_high = (counter >> 8) & 0xFF if self.sequence_high_in_checksum else None
        data[0] = checksum(data[1:], self.frame_id, sequence_high)
        return data

    def _refusal(self, signal: str, why: str) -> EncodeError:
        return EncodeError(f"{self.name}.{signal}: {why}")

    def counter_of(self, data: bytes) -> int:
        return self.counter_of_word(int.from_bytes(data, "little"))

    def counter_of_word(self, word: int) -> int:
        """`counter_of` the frame's bytes as one little-endian integer."""
        return word >> self.counter_start & self.counter_mask

    def decode(self, data: bytes) -> tuple[dict[str, Any], str | None]:
        """The physical values of a frame's signals (enum codes as names), and why the frame is
        invalid ("out_of_range", "undefined_value") or None."""
        return self.decode_word(int.from_bytes(data, "little"))

    def decode_word(self, word: int) -> tuple[dict[str, Any], str | None]:
        """`decode` of the frame's bytes as one little-endian integer."""
        values: dict[str, Any] = {}
        problem = None
        for name, start, mask, sign_bit, raw_min, raw_max, choices, integral, scale, offset in self._unpacking:
            raw = word >> start & mask
            if sign_bit and raw & sign_bit:
                raw -= mask + 1
            if not raw_min <= raw <= raw_max:
                problem = problem or "out_of_range"
            if choices is not None:
                choice = choices.get(raw)
                if choice is None:
                    problem = problem or "undefined_value"
                values[name] = choice if choice is not None else raw
            else:
                values[name] = raw if integral else raw * scale + offset
        return values, problem


CODECS = {message.name: MessageCodec(message) for message in DATABASE.messages}


def codecs_of(database: Database) -> dict[str, MessageCodec]:
    """The codecs of `database` (the module's own, compiled once, for the protocol's DBC)."""
    return CODECS if database is DATABASE else {m.name: MessageCodec(m) for m in database.messages}


# --- encoders: plain values -> can.Message ------------------------------------------------------
#
# Counters and sequence numbers may be passed free-running (the number of frames or samples sent
# so far); the frame carries them modulo their width. A value outside a signal's DBC range raises
# cantools.database.EncodeError: a frame never carries a silently saturated value.


def _frame(message_name: str, signals: dict, database: Database = DATABASE) -> can.Message:
    """The frame of `message_name` carrying `signals` (physical values), its checksum filled in."""
    codec = codecs_of(database)[message_name]
    return can.Message(arbitration_id=codec.frame_id, data=codec.encode(signals), is_extended_id=False)


def encode_estop(
    sender: str, reason: str | int, counter: int, database: Database = DATABASE
) -> can.Message:
    """EStop from node `sender` ("CONTROLLER" or "CRANE": each has its own ID), a reason name or code."""
    return _frame(f"EStop_{sender}", {"reason": reason, "counter": counter}, database)


def encode_drive_enable(nonce: int, counter: int, database: Database = DATABASE) -> can.Message:
    """DriveEnable echoing `nonce`, the nonce of the crane's newest CraneStatus."""
    return _frame("DriveEnable", {"nonce": nonce, "counter": counter}, database)


def encode_motor_command(
    trolley_voltage: float,
    slew_voltage: float,
    enable: bool,
    sample: int,
    counter: int,
    database: Database = DATABASE,
) -> can.Message:
    """MotorCommand: the two motor voltages (V, 1 mV resolution), the enable bit, and the
    sequence of the encoder sample it answers (free-running; the frame carries it mod 2^16)."""
    signals = {
        "trolley_voltage": trolley_voltage,
        "slew_voltage": slew_voltage,
        "enable": int(enable),
        "sample": sample % SEQUENCE_MODULUS,
        "counter": counter,
    }
    return _frame("MotorCommand", signals, database)


def encode_encoder_frames(
    counts: Sequence[int], sequence: int, database: Database = DATABASE
) -> tuple[can.Message, can.Message]:
    """EncoderA and EncoderB of one sample: `counts` in ENCODER_CHANNELS order, `sequence` the
    sample's number (free-running: EncoderA carries it mod 2^16, EncoderB mod 2^8)."""
    by_channel = dict(zip(ENCODER_CHANNELS, counts, strict=True))
    codecs = codecs_of(database)
    frames = []
    for name in ENCODER_MESSAGES:
        codec = codecs[name]
        signals = {channel: by_channel[channel] for channel in codec.fields if channel in by_channel}
        frames.append(can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                                  data=codec.encode({**signals, "sequence": sequence})))
    return frames[0], frames[1]


def encode_crane_status(
    limit_switches: Sequence[bool],
    drive_state: str | int,
    drive_fault: str | int,
    nonce: int,
    bus_clocked: bool,
    counter: int,
    database: Database = DATABASE,
) -> can.Message:
    """CraneStatus: switches pressed, in LIMIT_SWITCHES order; drive state and fault (name or
    code); the nonce a DriveEnable must echo; whether the crane is bus-clocked (lockstep)."""
    switches = {name: int(pressed) for name, pressed in zip(LIMIT_SWITCHES, limit_switches, strict=True)}
    signals = {**switches, "drive_state": drive_state, "drive_fault": drive_fault, "nonce": nonce,
               "bus_clocked": int(bus_clocked), "counter": counter}
    return _frame("CraneStatus", signals, database)


def encode_heartbeat(
    sender: str, node_state: str | int, uptime_ms: int, counter: int, database: Database = DATABASE
) -> can.Message:
    """Heartbeat of node `sender` ("CONTROLLER" or "CRANE"): its state and ms since start (mod 2^32)."""
    signals = {"node_id": sender, "node_state": node_state, "uptime": uptime_ms % 2**32, "counter": counter}
    return _frame(f"Heartbeat_{sender}", signals, database)


# --- the receiving side -------------------------------------------------------------------------


class Frame(NamedTuple):
    """One valid frame: its DBC message name and its signals (a tuple: one is made per frame
    received, three a millisecond).

    Signal values are physical (volts as float, counts and bits as int); an enum signal's value
    is its name from the DBC's value table ("watchdog_tripped").
    """

    name: str
    signals: dict[str, Any]  # float, int or str, by signal: the DBC says which


class StreamChange(NamedTuple):
    """A cyclic message's stream changed its E2E state (init, valid, invalid)."""

    message: str
    old: str
    new: str
    why: str

    def describe(self) -> str:
        return f"{self.message}: {self.old} -> {self.new} ({self.why})"


def max_counter_step(codec: MessageCodec) -> int:
    """The largest counter step a receiver takes as frames lost rather than as a counter error.

    A 4-bit counter cannot tell one lost frame from seventeen, so it allows none; the encoder
    frames' wider sequences allow up to MAX_LOST_SAMPLES lost at once (AUTOSAR's
    MaxDeltaCounter).
    """
    return 1 if codec.counter_modulus <= 16 else MAX_LOST_SAMPLES + 1


class _Stream:
    __slots__ = ("state", "last", "in_sequence")

    def __init__(self, counter: int):
        self.state = "init"
        self.last = counter
        self.in_sequence = 0  # consecutive in-sequence frames since the last counter error


class FrameChecker:
    """Validates the frames one node receives, and decodes only the valid ones.

    A frame is counted in `errors` (by ERROR_KINDS) and ignored if it is an error or remote
    frame, has an unknown ID or the wrong length, fails its checksum, repeats or skips its
    message's counter, belongs to a stream not trusted again yet after a counter error, carries
    a value outside its signal's range, or an enum value without a name. The frames of a stream's
    start, before it is trusted, are ignored too, but counted apart (`starting`): every stream
    starts so.

    Counters: each frame must carry its message's previous counter + 1 (modulo the counter's
    width; the wide encoder sequences may also step further forward, `max_counter_step`: frames
    lost, counted in `lost`). The reference moves with every frame whose checksum is good, so a
    sender that restarts, or a second stream interleaved with the first, keeps failing.

    The E2E state machine, per cyclic message (the DBC's GenMsgCycleTime): its stream starts in
    `init`, becomes `valid` after E2E_MIN_OK consecutive frames in sequence, and falls to
    `invalid` on any counter error, from which it needs E2E_MIN_OK consecutive frames in
    sequence again. Only a valid stream's frames are accepted. Each change is kept in
    `changes` (`pop_changes`) for its owner to report. Event messages (EStop, DriveEnable) are
    accepted from their first frame; a repeated or skipped counter is still refused.

    One checker per receiving node: the counters are its state.
    """

    def __init__(self, database: Database = DATABASE):
        self._codecs = {codec.frame_id: codec for codec in codecs_of(database).values()}
        self._streams: dict[int, _Stream] = {}
        self.errors: dict[str, int] = dict.fromkeys(ERROR_KINDS, 0)
        self.errors_by_message: defaultdict[str, Counter[str]] = defaultdict(Counter)
        self.accepted: Counter[str] = Counter()  # valid frames, by message name
        self.lost: Counter[str] = Counter()  # frames missing from a wide sequence's steps
        self.starting: Counter[str] = Counter()  # frames of a stream's start, before it is trusted
        self.changes: list[StreamChange] = []
        # The high byte of the sequence of the newest EncoderA in sequence: EncoderB's checksum
        # covers it (see `checksum`). None before the first: an EncoderB then fails its checksum.
        self._sequence_high: int | None = None

    def state(self, message_name: str) -> str:
        """The E2E state of a message's stream: "init" until its first frame, then as above."""
        codec = next(c for c in self._codecs.values() if c.name == message_name)
        stream = self._streams.get(codec.frame_id)
        return "init" if stream is None else stream.state

    def pop_changes(self) -> list[StreamChange]:
        changes, self.changes = self.changes, []
        return changes

    def check(self, frame: can.Message) -> Frame | None:
        """The decoded frame if it is valid, else None (and the reason counted)."""
        checked = self._check(frame)
        if isinstance(checked, _Rejection):
            self._reject(checked.kind, checked.codec)
            return None
        return checked

    def _check(self, frame: can.Message) -> Frame | _Rejection | None:
        """The checks in order; None for a stream's first frames, taken as its counter's start."""
        if frame.is_error_frame:
            return _Rejection("error_frame")
        codec = None if frame.is_extended_id else self._codecs.get(frame.arbitration_id)
        if frame.is_remote_frame:
            return _Rejection("remote_frame", codec)
        if codec is None:
            return _Rejection("unknown_id")
        data = bytes(frame.data)
        if len(data) != codec.length:
            return _Rejection("wrong_length", codec)
        if codec.sequence_high_in_checksum:
            if self._sequence_high is None or data[0] != checksum(data[1:], codec.frame_id, self._sequence_high):
                return _Rejection("bad_checksum", codec)
        elif data[0] != checksum(data[1:], codec.frame_id):
            return _Rejection("bad_checksum", codec)
        word = int.from_bytes(data, "little")
        counter = codec.counter_of_word(word)
        problem = self._follow_counter(codec, counter)
        if codec.name == ENCODER_MESSAGES[0] and problem not in ("repeated_counter", "skipped_counter"):
            self._sequence_high = counter >> 8  # an EncoderA in sequence: its EncoderB comes next
        if problem == "starting":
            return None
        if problem is not None:
            return _Rejection(problem, codec)
        signals, problem = codec.decode_word(word)
        if problem is not None:
            return _Rejection(problem, codec)
        self.accepted[codec.name] += 1
        return Frame(codec.name, signals)

    def _follow_counter(self, codec: MessageCodec, counter: int) -> str | None:
        """Update the message's stream with an intact frame's counter; the error kind, if any."""
        stream = self._streams.get(codec.frame_id)
        if stream is None:  # the first frame: nothing to compare it with
            stream = self._streams[codec.frame_id] = _Stream(counter)
            if codec.cyclic:
                return self._untrusted(codec, stream)
            self.starting[codec.name] += 1
            return "starting"
        step = (counter - stream.last) % codec.counter_modulus
        stream.last = counter
        if step == 0 or step > max_counter_step(codec):
            stream.in_sequence = 0
            error = "repeated_counter" if step == 0 else "skipped_counter"
            if codec.cyclic and stream.state == "valid":
                self._change(codec, stream, "invalid", error.replace("_", " "))
            return error
        if step > 1:
            self.lost[codec.name] += step - 1
        if not codec.cyclic or stream.state == "valid":
            return None
        stream.in_sequence += 1
        if stream.in_sequence >= E2E_MIN_OK:
            self._change(codec, stream, "valid", f"{E2E_MIN_OK} frames in sequence")
            return None
        return self._untrusted(codec, stream)

    def _untrusted(self, codec: MessageCodec, stream: _Stream) -> str | None:
        """A frame of a stream not trusted yet: at the start that is expected (`starting`, not an
        error); after a counter error it is one ("stream_invalid")."""
        if stream.state == "init":
            self.starting[codec.name] += 1
            return "starting"
        return "stream_invalid"

    def _change(self, codec: MessageCodec, stream: _Stream, state: str, why: str) -> None:
        self.changes.append(StreamChange(codec.name, stream.state, state, why))
        stream.state = state

    def _reject(self, kind: str, codec: MessageCodec | None = None) -> None:
        """Count a bad frame of `kind`, against its message where the ID is known."""
        self.errors[kind] += 1
        if codec is not None:
            self.errors_by_message[codec.name][kind] += 1


class _Rejection(NamedTuple):
    kind: str
    codec: MessageCodec | None = None


class EncoderSample(NamedTuple):
    """The five encoder counts of one sample, in ENCODER_CHANNELS order, and its sequence
    (EncoderA's, 16 bits)."""

    sequence: int
    counts: tuple[int, ...]  # one per ENCODER_CHANNELS


_LOW_BYTE = 0xFF


class EncoderAssembler:
    """Pairs the EncoderA and EncoderB frames of one sample into its five counts.

    EncoderA carries the sample's 16-bit sequence, EncoderB its low 8 bits, and the sender sends
    them back to back, A first: a pair is an EncoderA and the EncoderB that comes next with the
    same low 8 bits. A B without its A waiting is dropped, and the FrameChecker has checked a
    B's checksum, which covers the high 8 bits, against the A before it: a forged or replayed B
    pairs only if it slips between a real A and its B with that sample's whole sequence.
    `latest` is the newest complete sample; each completed pair replaces it, so a reader
    always takes the newest and nothing queues up. Halves of different
    samples are never combined: an A waits for its B until a newer A replaces it, or a B of
    another sample drops it; each half left without its partner counts as `incomplete`.
    """

    def __init__(self):
        self.latest: EncoderSample | None = None
        self.completed = 0
        self.incomplete = 0
        self._first: Frame | None = None  # the newest EncoderA without its EncoderB

    def add(self, frame: Frame) -> EncoderSample | None:
        """Take a valid frame; return the sample it completes, if any.

        Frames of other messages are ignored, so a receive loop can hand it every frame its
        FrameChecker accepts.
        """
        if frame.name == ENCODER_MESSAGES[0]:
            if self._first is not None:
                self.incomplete += 1
            self._first = frame
            return None
        if frame.name != ENCODER_MESSAGES[1]:
            return None
        first, self._first = self._first, None
        if first is None or frame.signals["sequence"] != first.signals["sequence"] & _LOW_BYTE:
            self.incomplete += 1 + (first is not None)
            return None
        signals = {**first.signals, **frame.signals}
        counts = tuple([signals[channel] for channel in ENCODER_CHANNELS])
        self.latest = EncoderSample(first.signals["sequence"], counts)
        self.completed += 1
        return self.latest


def unwrap_sequence(sequence: int, previous: int) -> int:
    """The free-running sample number of a 16-bit `sequence`: the one nearest after or before
    `previous` (a free-running number) that has these 16 bits."""
    step = (sequence - previous) % SEQUENCE_MODULUS
    if step >= SEQUENCE_MODULUS // 2:
        step -= SEQUENCE_MODULUS
    return previous + step


# --- bus load -----------------------------------------------------------------------------------


def frame_bits(data_bytes: int) -> int:
    """Bits on the wire of a CAN 2.0A (11-bit ID) data frame with `data_bytes` bytes, worst case.

    47 + 8n bits without stuffing: SOF, ID, RTR, IDE, r0, DLC, CRC, the delimiters, ACK, EOF and
    the 3-bit interframe space. The 34 + 8n bits from SOF to the end of the CRC are stuffed: in
    the worst case after the first five equal bits and then after every four, which adds
    floor((34 + 8n - 1) / 4) bits.
    """
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


class BusLoadRow(NamedTuple):
    message: str
    data_bytes: int
    frames_per_second: float
    bits_per_frame: int

    @property
    def bits_per_second(self) -> float:
        return self.frames_per_second * self.bits_per_frame


def cycle_time_s(message_name: str, database: Database = DATABASE) -> float:
    """A cyclic message's period (its GenMsgCycleTime), in seconds."""
    cycle_ms = database.get_message_by_name(message_name).cycle_time
    if cycle_ms is None:
        raise ValueError(f"the DBC gives {message_name} no cycle time (GenMsgCycleTime)")
    return cycle_ms / 1000


def bus_load(database: Database = DATABASE) -> tuple[list[BusLoadRow], int]:
    """The DBC's cyclic messages at their cycle times (GenMsgCycleTime), and the bitrate (Baudrate)."""
    rows = [
        BusLoadRow(message.name, message.length, 1000.0 / message.cycle_time, frame_bits(message.length))
        for message in database.messages
        if message.cycle_time
    ]
    assert database.dbc is not None, "a database loaded from DBC has its DBC specifics"
    return rows, int(database.dbc.attributes["Baudrate"].value)


def format_bus_load(rows: list[BusLoadRow], bitrate: int) -> str:
    """A Markdown table of `rows` with their total and the share of `bitrate` they take."""
    lines = [
        "| message | data bytes | frames/s | bits/frame (worst case) | bits/s | bus load |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row.message} | {row.data_bytes} | {row.frames_per_second:.0f} | {row.bits_per_frame}"
            f" | {row.bits_per_second:.0f} | {100 * row.bits_per_second / bitrate:.2f} % |"
        )
    frames = sum(row.frames_per_second for row in rows)
    bits = sum(row.bits_per_second for row in rows)
    lines.append(f"| **total** | | {frames:.0f} | | {bits:.0f} | {100 * bits / bitrate:.2f} % |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m drivers.can.protocol", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--bus-load", action="store_true", help="print the bus load of the cyclic frames")
    parser.add_argument("--dbc", type=Path, default=DBC_PATH, help="the DBC file (default: %(default)s)")
    args = parser.parse_args(argv)
    if not args.bus_load:
        parser.error("nothing to do: give --bus-load")
    rows, bitrate = bus_load(load_database(args.dbc))
    print(f"{bitrate / 1e6:g} Mbit/s bus, cycle times from {args.dbc.name}")
    print(format_bus_load(rows, bitrate))


if __name__ == "__main__":
    main()
