"""The run log's writer thread: order, drops, crash safety and failures, on real files.

Slow or broken disks are stood in for by file objects (McapLog accepts an open binary file)
that wait on an Event or raise, never by patching the log's own code.
"""

import errno
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from hil.mcap_log import CHUNK_SIZE, LogError, McapLog, read_run

REPO = Path(__file__).resolve().parents[1]
PERIOD = 1e-3  # s: a 1 kHz loop


def truth(t: float) -> dict:
    return {"t": t, "x": np.full(8, t)}


def times(n: int) -> np.ndarray:
    return np.arange(n) * PERIOD


def truth_x(t: np.ndarray) -> np.ndarray:
    """The x column of truth() messages read back at times t: (n, 8), every element its t."""
    return np.repeat(t[:, None], 8, axis=1)


class _FileStandIn:
    """A real file on disk behind the three methods mcap's writer uses."""

    def __init__(self, path: Path):
        self._file = open(path, "wb")

    def write(self, data: bytes) -> int:
        return self._file.write(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class StalledDisk(_FileStandIn):
    """Every write waits until the test opens the gate."""

    def __init__(self, path: Path):
        super().__init__(path)
        self.writer_waiting = threading.Event()
        self.gate = threading.Event()

    def write(self, data: bytes) -> int:
        self.writer_waiting.set()
        self.gate.wait()
        return super().write(data)


class FullDisk(_FileStandIn):
    """A disk with room for `capacity` bytes: a write that does not fit raises ENOSPC."""

    def __init__(self, path: Path, capacity: int):
        super().__init__(path)
        self.capacity = capacity

    def write(self, data: bytes) -> int:
        if self.tell() + len(data) > self.capacity:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)


def test_messages_written_by_the_caller_all_arrive_in_order_with_their_times(tmp_path):
    path = tmp_path / "run.mcap"
    ticks = 3000  # several 64 KiB chunks
    x = np.empty(8)  # one buffer, overwritten every tick as the loop does
    written = []
    # Room for every message, so none may be dropped however the writer thread is scheduled.
    with McapLog(path, queue_size=2 * ticks) as log:
        for t in times(ticks):
            x[:] = t
            log.write("/plant/truth", t, {"t": t, "x": x})
            log.write("/crane/command", t, {"t": t, "u_requested": x[:2], "u_applied": x[2:4]})
            written += [("/plant/truth", t), ("/crane/command", t)]
    assert log.dropped == 0

    with open(path, "rb") as stream:
        found = [
            (channel.topic, message.log_time, json.loads(message.data))
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)
        ]
    assert [(topic, log_time, message["t"]) for topic, log_time, message in found] == [
        (topic, round(t * 1e9), t) for topic, t in written
    ]

    run = read_run(path)
    assert run.complete
    assert run.metadata["log_stats"] == {"messages": str(len(written)), "dropped": "0"}
    # Each message kept the buffer's value of its own tick, not a later one.
    np.testing.assert_array_equal(run.series("/plant/truth")["x"], truth_x(times(ticks)))
    np.testing.assert_array_equal(run.series("/crane/command")["t"], times(ticks))


def test_a_full_queue_drops_and_counts_without_blocking_the_caller(tmp_path):
    path = tmp_path / "run.mcap"
    disk = StalledDisk(path)
    queue_size, total = 4, 100
    with McapLog(disk, queue_size=queue_size) as log:
        try:
            disk.writer_waiting.wait()  # the writer thread is stuck writing the file's header
            for t in times(total):
                log.write("/plant/truth", t, truth(t))
            # Every write has returned while the writer thread was still stuck.
            assert not disk.gate.is_set()
            assert log.dropped == total - queue_size
            assert log.dropped_by_topic == {"/plant/truth": total - queue_size}
        finally:
            disk.gate.set()
    disk.close()

    run = read_run(path)
    np.testing.assert_array_equal(run.series("/plant/truth")["t"], times(queue_size))
    assert run.metadata["log_stats"] == {
        "messages": str(queue_size),
        "dropped": str(total - queue_size),
        "dropped /plant/truth": str(total - queue_size),
    }


def test_an_unthreaded_log_loses_nothing_however_fast_the_caller_writes(tmp_path):
    path = tmp_path / "run.mcap"
    n = 2000  # far more than the queue holds, written faster than a writer thread writes
    threads = {thread.name for thread in threading.enumerate()}
    with McapLog(path, queue_size=4, threaded=False) as log:
        for t in times(n):
            log.write("/plant/truth", t, truth(t))
        assert {thread.name for thread in threading.enumerate()} == threads  # no writer thread
    assert log.dropped == 0
    np.testing.assert_array_equal(read_run(path).series("/plant/truth")["t"], times(n))


# Writes /plant/truth like a 1 kHz loop would, announces when `announce_after` messages are
# written, and goes on until it is killed.
_WRITER_PROCESS = """
import sys, time
import numpy as np
from hil.mcap_log import McapLog

path, announce_after = sys.argv[1], int(sys.argv[2])
log = McapLog(path)
k = 0
while True:
    t = k * 1e-3
    log.write("/plant/truth", t, {"t": t, "x": np.full(8, t)})
    k += 1
    if k == announce_after:
        print("written", flush=True)
    time.sleep(1e-4)  # a control loop idles between ticks; the writer thread runs then
"""


def test_after_kill_9_every_completed_chunk_is_readable(tmp_path):
    path = tmp_path / "killed.mcap"
    # Messages one 64 KiB chunk holds (31 bytes of record header each); announcing after 12
    # chunks' worth leaves even a writer that is several chunks behind above half of them.
    record_bytes = len(orjson.dumps(truth(1.234), option=orjson.OPT_SERIALIZE_NUMPY)) + 31
    announce_after = 12 * (CHUNK_SIZE // record_bytes)
    process = subprocess.Popen(
        [sys.executable, "-c", _WRITER_PROCESS, str(path), str(announce_after)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = process.stdout.readline()
    finally:
        process.send_signal(signal.SIGKILL)  # also if reading failed: never leave it running
        _, stderr = process.communicate()
    assert line == "written\n", stderr
    assert process.returncode == -signal.SIGKILL

    run = read_run(path)
    assert not run.complete
    assert "log_stats" not in run.metadata
    t = run.series("/plant/truth")["t"]
    assert len(t) >= announce_after // 2
    assert np.all(np.diff(t) > 0)
    np.testing.assert_array_equal(run.series("/plant/truth")["x"], truth_x(t))


def test_a_log_cut_off_anywhere_holds_every_chunk_before_the_cut(tmp_path):
    whole = tmp_path / "whole.mcap"
    n = 3000
    with McapLog(whole) as log:
        for t in times(n):
            log.write("/plant/truth", t, truth(t))
    data = whole.read_bytes()
    with open(whole, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 3
    chunk_ends = [chunk.chunk_start_offset + chunk.chunk_length for chunk in chunks]
    # Cuts at, and one byte either side of, every chunk's end, and spread over the whole file
    # from the first chunk on (so through the summary and footer too).
    cuts = sorted({end + d for end in chunk_ends for d in (-1, 0, 1)}
                  | set(range(chunks[0].chunk_start_offset, len(data), len(data) // 40)))
    cut_file = tmp_path / "cut.mcap"
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        run = read_run(cut_file)
        assert not run.complete, cut
        read_t = run.series("/plant/truth")["t"] if run.topics else np.array([])
        np.testing.assert_array_equal(read_t, times(len(read_t)), err_msg=f"cut at {cut}")
        completed = [chunk for chunk, end in zip(chunks, chunk_ends) if end <= cut]
        if completed:
            last_time = completed[-1].message_end_time
            assert len(read_t) >= np.count_nonzero(np.round(times(n) * 1e9) <= last_time), cut


def test_a_failing_disk_is_raised_by_close_and_later_writes_are_dropped(tmp_path):
    path = tmp_path / "run.mcap"
    disk = FullDisk(path, capacity=2 * CHUNK_SIZE)
    log = McapLog(disk)
    try:
        k = 0
        while log.error is None:  # until the writer thread has hit the full disk
            log.write("/plant/truth", k * PERIOD, truth(k * PERIOD))
            k += 1
        dropped = log.dropped
        log.write("/plant/truth", k * PERIOD, truth(k * PERIOD))
        assert log.dropped == dropped + 1
    finally:  # closed whatever happened: an open log's writer thread would keep pytest running
        with pytest.raises(LogError, match="No space left on device") as raised:
            log.close()
    assert isinstance(raised.value.__cause__, OSError)
    assert raised.value.__cause__.errno == errno.ENOSPC
    assert log.close() == dropped + 1  # once raised, closing again only reports
    disk.close()

    run = read_run(path)  # what reached the disk before it filled is still readable
    assert not run.complete
    read_t = run.series("/plant/truth")["t"]
    np.testing.assert_array_equal(read_t, times(len(read_t)))


def test_an_unknown_topic_is_refused_in_the_caller_and_the_log_goes_on(tmp_path):
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        with pytest.raises(ValueError, match="/crane/nonsense"):
            log.write("/crane/nonsense", 0.0, {"t": 0.0})
        log.write("/plant/truth", 0.0, truth(0.0))
    assert log.error is None
    assert log.dropped == 0
    assert read_run(path).series("/plant/truth")["t"].tolist() == [0.0]


def test_metadata_that_is_not_strings_is_refused_before_anything_starts(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(TypeError, match="config"):
        McapLog(path, metadata={"config": {"duration_s": 25.0}})
    assert not path.exists()
    assert "mcap-writer" not in {thread.name for thread in threading.enumerate()}


def test_timing_every_tick_and_sparse_safety_events_round_trip(tmp_path):
    path = tmp_path / "run.mcap"
    ticks = 5
    events = [
        (0.001, "voltage_clamped", "u1 (trolley) requested 12 V, limit 10 V", False),
        (0.004, "swing_trip", "x3 (in-plane swing) = 0.31 rad is beyond 0.3 rad", True),
    ]
    with McapLog(path) as log:
        for k, t in enumerate(times(ticks)):
            log.write("/crane/timing", t, {
                "t": t, "dt_s": PERIOD, "lateness_s": 1e-6 * k, "read_s": 1.2e-5,
                "update_s": 4.0e-5, "write_s": 9e-6, "total_s": 6.5e-5, "missed_ticks": k % 2,
            })
        for t, event, detail, fault in events:
            message = {"t": t, "event": event, "detail": detail, "fault": fault}
            log.write("/crane/safety", t, message)
    run = read_run(path)

    timing = run.series("/crane/timing")
    np.testing.assert_array_equal(timing["t"], times(ticks))
    np.testing.assert_array_equal(timing["lateness_s"], 1e-6 * np.arange(ticks))
    assert timing["missed_ticks"].dtype.kind == "i"
    assert timing["missed_ticks"].tolist() == [0, 1, 0, 1, 0]

    safety = run.series("/crane/safety")
    assert safety["t"].tolist() == [t for t, *_ in events]
    assert safety["event"].tolist() == [event for _, event, *_ in events]
    assert safety["detail"].tolist() == [detail for _, _, detail, _ in events]
    assert safety["fault"].dtype == bool
    assert safety["fault"].tolist() == [False, True]
