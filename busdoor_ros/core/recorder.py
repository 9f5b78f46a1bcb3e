"""On-board recording: serialized messages -> rosbag2 (mcap) splits with retention, crash-safe.

A split is written into `<directory>/.partial/<name>/` and moved to `<directory>/<name>/` once
closed (metadata written, files fsync'd), so every bag in the directory is complete and opens
with core.bags.read_recording or replays with replay_node. rosbags ends an mcap chunk at 1 MiB
of messages; the recorder ends it sooner (rosbags' own close_chunk) once its oldest message is
chunk_s older than the newest one or than the wall clock, and fsyncs each chunk as it lands, so
a crash or a power loss loses at most the open split's pending chunk, chunk_s of data. A
progress record in the open split (first and newest stamp, messages written: one pwrite per
message, synced with each chunk) lets the next start say what the crash cost: salvage() turns
the complete chunks into a closed split and reports per split the messages salvaged, lost and
the lost span (stats.crashes). Splits are cut by data time (split_duration_s) and/or message
bytes (split_size_mb); the oldest closed splits are deleted beyond max_splits or max_total_mb.
Split names carry the wall clock at the split's start (what a person sorts and deletes by);
stamps stay the data's.

Only splits this recorder wrote are ever deleted or salvaged: their metadata.yaml carries
custom_data `busdoor_recorder: <prefix>`, and .partial/ entries must have a split's name.
One recorder per directory: a lock file (`.busdoor_recorder.lock`, flock) refuses a second
one. On start, retention runs before salvage (so max_total_mb frees space first); split numbers
continue after every name present (closed, open or salvaged), so a crash never makes two
splits share an index. Disk full (ENOSPC, EDQUOT) never raises: the open split is abandoned
to .partial/ (salvaged later), the oldest own split is deleted when a retention limit is set,
and every message that could not be kept is counted in stats.lost_messages.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import shutil
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from busdoor_ros.core.bag_meta import rosbags_qos, stamp_distro
from busdoor_ros.core.errors import BagError, ParameterError
from busdoor_ros.core.imu_cdr import header_stamp_ns  # noqa: F401 (the recorder's log time)

if sys.version_info >= (3, 14):
    from compression import zstd
else:  # what rosbags itself uses for mcap chunks
    from backports import zstd

PARTIAL_DIR = ".partial"
LOCK_FILE = ".busdoor_recorder.lock"
OWNER_KEY = "busdoor_recorder"  # custom_data key in metadata.yaml: the prefix that wrote it
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
_RETRY_NS = 1_000_000_000  # after a disk-full failure, data seconds before the next try
_SALVAGE = ".salvage"
_NAME = re.compile(r"^(?P<prefix>.+)_(?P<index>\d{5,})_\d{8}T\d{6}Z$")
_MCAP_MAGIC = b"\x89MCAP0\r\n"
PROGRESS_FILE = "busdoor_progress"  # in an open split's folder; removed when the split closes
_PROGRESS = struct.Struct("<qqq")  # first stamp ns, newest stamp ns, messages written


@dataclass(frozen=True)
class CrashReport:
    """What a crash cost one split, found at the next start. Exact after a process crash (the
    progress record is in the page cache); after a power cut they count from the last record
    that reached the disk (synced with each chunk), so they may fall short by up to chunk_s.
    lost_* are None when the split has no progress record at all."""

    split: str  # the split's name
    salvaged_messages: int
    lost_messages: int | None
    lost_span_s: float | None  # data time from the last salvaged message to the newest written


@dataclass
class RecorderStats:
    messages: int = 0  # written since start
    splits_closed: int = 0
    splits_deleted: int = 0
    salvaged_messages: int = 0  # recovered from splits a crash left open
    lost_messages: int = 0  # could not be kept (disk full)
    deleted_messages: int = 0  # in splits retention deleted: messages = kept + lost + deleted
    disk_full_events: int = 0
    unsalvaged_splits: int = 0  # left in .partial/ for a later start (no space to salvage)
    crash_lost_messages: int = 0  # written before a crash, not in a complete chunk (sum)
    crash_lost_s: float = 0.0  # their data span, summed over the crashed splits
    crashes: list[CrashReport] = field(default_factory=list)  # one per split a crash left
    current: str = ""  # name of the open split
    closed: list[Path] = field(default_factory=list)  # closed this run, oldest first


class BagRecorder:
    """Writes messages to rosbag2 splits in `directory`; call close() to flush the last one."""

    def __init__(
        self,
        directory: str | Path,
        *,
        prefix: str = "busdoor",
        storage: str = "mcap",
        split_duration_s: float | None = 60.0,
        split_size_mb: float | None = None,
        chunk_s: float = 1.0,
        max_splits: int | None = None,
        max_total_mb: float | None = None,
        fsync: bool = True,
    ) -> None:
        if storage != "mcap":
            raise ParameterError(f"storage: only 'mcap' is recorded, got {storage!r}")
        if not re.fullmatch(r"[\w.-]+", prefix):
            raise ParameterError(f"prefix: letters, digits, '_', '.', '-' only, got {prefix!r}")
        limits = {"split_duration_s": split_duration_s, "split_size_mb": split_size_mb,
                  "max_total_mb": max_total_mb, "chunk_s": chunk_s}  # fmt: skip
        for name, value in limits.items():
            if value is not None and not value > 0:
                raise ParameterError(f"{name}: must be > 0 (or unset), got {value!r}")
        if max_splits is not None and max_splits < 1:
            raise ParameterError(f"max_splits: must be >= 1 (or unset), got {max_splits!r}")
        self.directory = Path(directory).expanduser()
        self.prefix = prefix
        self.split_duration_ns = None if split_duration_s is None else int(split_duration_s * 1e9)
        self.split_size_bytes = None if split_size_mb is None else int(split_size_mb * 1e6)
        self.chunk_ns = int(chunk_s * 1e9)
        self.max_splits, self.max_total_mb = max_splits, max_total_mb
        # topic -> QoS dicts (core.bag_meta) its publishers offered; written with the topic
        self.offered_qos: dict[str, list[dict]] = {}
        self.fsync = fsync
        self.stats = RecorderStats()
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = _lock_directory(self.directory)
        try:
            (self.directory / PARTIAL_DIR).mkdir(exist_ok=True)
        except OSError as exc:
            self._lock.close()
            raise ParameterError(f"directory {self.directory}: {exc.strerror}") from None
        self._writer = None
        self._conns: dict[str, object] = {}
        self._split_start_ns = 0
        self._split_bytes = 0
        self._split_messages = 0
        self._synced_messages = 0  # of the open split, in chunks that reached the disk
        self._synced_bytes = 0  # mcap file size up to the last synced chunk
        self._chunks_synced = 0
        self._progress_fd: int | None = None
        self._first_stamp_ns = 0
        self._newest_stamp_ns = 0
        self._pending_since = 0.0  # monotonic s of the pending chunk's first message
        self._retry_after_ns: int | None = None
        self._next_index = 1 + max((i for _, i in self._all_names()), default=0)
        self._apply_retention()
        for partial in self._own_partials():
            self._salvage(partial)

    def _all_names(self) -> list[tuple[Path, int]]:
        """Every entry named like one of our splits, closed or in .partial/, owned or not."""
        found = []
        for folder in (self.directory, self.directory / PARTIAL_DIR):
            for path in folder.iterdir():
                match = _NAME.match(path.name.removesuffix(_SALVAGE))
                if match and match["prefix"] == self.prefix:
                    found.append((path, int(match["index"])))
        return found

    def _own_partials(self) -> list[Path]:
        """Open splits a crash left (our names, real folders); a half-done salvage is dropped."""
        out = []
        for path in sorted((self.directory / PARTIAL_DIR).iterdir()):
            if path.is_symlink() or not path.is_dir():
                continue
            if path.name.endswith(_SALVAGE) and _NAME.match(path.name.removesuffix(_SALVAGE)):
                shutil.rmtree(path, ignore_errors=True)  # ours: the original is still there
                continue
            match = _NAME.match(path.name)
            if match and match["prefix"] == self.prefix:
                out.append(path)
        return out

    def release(self) -> None:
        """Close the open split and give up the directory lock (the recorder is done)."""
        self.close()
        self._lock.close()

    # ------------------------------------------------------------ writing

    def write(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """Append one serialized (CDR) message with log time stamp_ns (never raises on disk full:
        the message is counted in stats.lost_messages)."""
        self.stats.messages += 1
        if self._retry_after_ns is not None:
            if stamp_ns < self._retry_after_ns:
                self.stats.lost_messages += 1
                return
            self._retry_after_ns = None
        untaken = 1  # this message, until the open split counts it
        try:
            if self._writer is not None and self._split_due(stamp_ns, len(data)):
                self._close_split()
            if self._writer is None:
                self._open_split(stamp_ns)
            conn = self._conns.get(topic)
            if conn is None:
                offered = [rosbags_qos(q) for q in self.offered_qos.get(topic, [])]
                conn = self._conns[topic] = self._writer.add_connection(
                    topic, msgtype, typestore=self._store, offered_qos_profiles=offered
                )
            self._writer.write(conn, stamp_ns, data)
            self._split_bytes += len(data)
            self._split_messages += 1
            untaken = 0
            self._newest_stamp_ns = max(self._newest_stamp_ns, stamp_ns)
            self._write_progress()
            self._end_chunk_if_due(stamp_ns)
            self._sync_new_chunks()
        except OSError as exc:
            if exc.errno not in _DISK_FULL:
                raise
            self._disk_full(stamp_ns, this_message=untaken)

    def flush_due(self) -> None:
        """End the pending chunk if its first message came chunk_s ago on the wall clock: the
        bound holds when the stream stops (a node calls this from a timer)."""
        if self._writer is None:
            return
        try:
            self._end_chunk_if_due(None)
            self._sync_new_chunks()
        except OSError as exc:
            if exc.errno not in _DISK_FULL:
                raise
            self._disk_full(None, this_message=0)

    def close(self) -> None:
        """Close the open split (flushes its last chunk); the recorder may be written to again."""
        if self._writer is not None:
            try:
                self._close_split()
            except OSError as exc:
                if exc.errno not in _DISK_FULL:
                    raise
                self._disk_full(None, this_message=0)

    def _disk_full(self, stamp_ns: int | None, this_message: int) -> None:
        """Abandon the open split to .partial/ (its flushed chunks are salvaged on a later start),
        count what is lost, free space by retention, retry after _RETRY_NS of data time."""
        self.stats.disk_full_events += 1
        lost = this_message
        if self._progress_fd is not None:  # lost_messages counts the rest: salvage must not
            with contextlib.suppress(OSError):
                os.pwrite(self._progress_fd, _PROGRESS.pack(
                    self._first_stamp_ns, self._first_stamp_ns, self._synced_messages), 0)
                os.close(self._progress_fd)
            self._progress_fd = None
        writer, self._writer = self._writer, None
        if writer is not None:
            lost += self._split_messages - self._synced_messages
            storage = getattr(writer, "storage", None)
            with contextlib.suppress(Exception):
                storage.bio.close()
            # Keep exactly the synced chunks (what was not counted lost) for a later salvage:
            # a close() that failed half-way may have written more, which would count twice.
            with contextlib.suppress(Exception):
                os.truncate(storage.path, self._synced_bytes)
        self.stats.lost_messages += lost
        self.stats.current = ""
        if self.max_splits is not None or self.max_total_mb is not None:
            own = [path for path, _ in self._closed_splits()]
            if own:  # disk full overrides the kept count: the newest data matters more
                self._delete(own[0])
        if stamp_ns is not None:
            self._retry_after_ns = stamp_ns + _RETRY_NS

    def _split_due(self, stamp_ns: int, size: int) -> bool:
        if self.split_duration_ns is not None and stamp_ns - self._split_start_ns >= (
            self.split_duration_ns
        ):
            return True
        return (
            self.split_size_bytes is not None and self._split_bytes + size > self.split_size_bytes
        )

    def _open_split(self, stamp_ns: int) -> None:
        # rosbags: half a second of imports, paid once recording starts
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self._store = get_typestore(Stores.ROS2_JAZZY)
        # the wall clock, not the data's stamps: a replay of old data must not write 1970 names
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        name = f"{self.prefix}_{self._next_index:05d}_{stamp}"
        self._next_index += 1
        writer = Writer(self.directory / PARTIAL_DIR / name, version=9,
                        storage_plugin=StoragePlugin.MCAP)  # fmt: skip
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.set_custom_data(OWNER_KEY, self.prefix)
        writer.open()
        self._writer, self._conns = writer, {}
        self._split_start_ns, self._split_bytes, self._chunks_synced = stamp_ns, 0, 0
        self._split_messages = self._synced_messages = self._synced_bytes = 0
        self._first_stamp_ns = self._newest_stamp_ns = stamp_ns
        self._pending_since = 0.0
        self._progress_fd = os.open(writer.path / PROGRESS_FILE, os.O_WRONLY | os.O_CREAT, 0o644)
        self.stats.current = name

    def _write_progress(self) -> None:
        """One pwrite per message: in the page cache at once, so a process crash keeps it."""
        record = _PROGRESS.pack(self._first_stamp_ns, self._newest_stamp_ns, self._split_messages)
        os.pwrite(self._progress_fd, record, 0)

    def _drop_progress(self) -> None:
        if self._progress_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._progress_fd)
            with contextlib.suppress(OSError):
                (self._writer.path / PROGRESS_FILE).unlink()
        self._progress_fd = None

    def _end_chunk_if_due(self, stamp_ns: int | None) -> None:
        """rosbags ends a chunk at 1 MiB; end it sooner once its oldest message is chunk_s older
        than `stamp_ns` (data time) or than the wall clock (stamp_ns None: no new message)."""
        storage = self._writer.storage
        pending = storage.chunk
        if not pending.msgs:
            return
        now = time.monotonic()
        if self._pending_since == 0.0:
            self._pending_since = now
        old_data = stamp_ns is not None and stamp_ns - pending.message_start_time >= self.chunk_ns
        if old_data or now - self._pending_since >= self.chunk_ns / 1e9:
            storage.close_chunk()

    def _sync_new_chunks(self) -> None:
        """fsync each mcap chunk as rosbags writes it: what a crash can lose is the pending one."""
        storage = getattr(self._writer, "storage", None)
        chunks = getattr(storage, "chunks", None)
        if chunks is None or len(chunks) == self._chunks_synced:
            return
        self._chunks_synced = len(chunks)
        self._pending_since = 0.0
        storage.bio.flush()
        pending = sum(len(v) for v in storage.chunk.msgs.values())
        self._synced_messages = self._split_messages - pending
        self._synced_bytes = storage.bio.tell()
        if self.fsync:
            os.fsync(storage.bio.fileno())
            os.fsync(self._progress_fd)  # a power cut then still finds a record this recent

    def _close_split(self) -> None:
        writer = self._writer
        writer.close()  # on disk full the writer stays set: _disk_full counts its messages
        self._drop_progress()
        self._writer = None
        self._finish(writer.path)

    def _finish(self, partial: Path, name: str | None = None) -> None:
        """Make a written split durable and move it out of .partial/ (under `name`, default its
        own; a fresh index if a split of that name exists already)."""
        stamp_distro(partial)
        if self.fsync:
            for path in partial.iterdir():
                _fsync_path(path)
        final = self.directory / (name or partial.name)
        if final.exists():
            stamp = _NAME.match(final.name).group(0).rsplit("_", 1)[1]
            final = self.directory / f"{self.prefix}_{self._next_index:05d}_{stamp}"
            self._next_index += 1
        os.replace(partial, final)
        if self.fsync:
            _fsync_path(self.directory)
        self.stats.splits_closed += 1
        self.stats.closed.append(final)
        self.stats.current = ""
        self._apply_retention()

    # ------------------------------------------------------------ retention

    def _closed_splits(self) -> list[tuple[Path, int]]:
        found = []
        for path in self.directory.iterdir():
            match = _NAME.match(path.name)
            if match and match["prefix"] == self.prefix and self._wrote(path):
                found.append((path, int(match["index"])))
        return sorted(found, key=lambda item: item[1])

    def _wrote(self, path: Path) -> bool:
        """A real folder whose metadata.yaml says this recorder (prefix) wrote it."""
        if path.is_symlink() or not path.is_dir():
            return False
        try:
            text = (path / "metadata.yaml").read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            return False
        match = re.search(rf"^\s*{OWNER_KEY}:\s*['\"]?([\w.-]+)", text, re.MULTILINE)
        return bool(match and match[1] == self.prefix)

    def _apply_retention(self) -> None:
        splits = [path for path, _ in self._closed_splits()]
        sizes = {path: sum(f.stat().st_size for f in path.iterdir()) for path in splits}
        total = sum(sizes.values())
        while len(splits) > 1 and (
            (self.max_splits is not None and len(splits) > self.max_splits)
            or (self.max_total_mb is not None and total > self.max_total_mb * 1e6)
        ):
            oldest = splits.pop(0)
            total -= sizes[oldest]
            self._delete(oldest)

    def _delete(self, split: Path) -> None:
        """Retention: remove one own closed split, counting its messages."""
        text = (split / "metadata.yaml").read_text(encoding="utf-8", errors="replace")
        count = re.search(r"^  message_count:\s*(\d+)", text, re.MULTILINE)
        shutil.rmtree(split, ignore_errors=True)
        self.stats.splits_deleted += 1
        self.stats.deleted_messages += int(count[1]) if count else 0

    # ------------------------------------------------------------ crash recovery

    def _salvage(self, partial: Path) -> None:
        """A split a crash left open: keep its complete chunks as a closed split, drop the rest.

        Written beside it as `<name>.salvage` first, so a crash or a full disk during salvage
        loses nothing: the original is removed only once the copy is complete. On disk full
        the oldest own split is deleted (when a retention limit is set) and salvage tried once
        more; failing that the split stays in .partial/ for a later start (counted)."""
        mcaps = sorted(partial.glob("*.mcap"))
        messages = []
        with contextlib.suppress(BagError, OSError):
            messages = read_mcap_prefix(mcaps[0]) if mcaps else []
        self._report_crash(partial, messages)
        if not messages:
            shutil.rmtree(partial, ignore_errors=True)
            return
        for attempt in range(2):
            copy = partial.with_name(partial.name + _SALVAGE)
            try:
                self._write_copy(copy, messages)
                break
            except OSError as exc:
                shutil.rmtree(copy, ignore_errors=True)
                if exc.errno not in _DISK_FULL:
                    raise
                if attempt == 0 and self._closed_splits() and (
                    self.max_splits is not None or self.max_total_mb is not None
                ):
                    self._delete(self._closed_splits()[0][0])
                    continue
                self.stats.disk_full_events += 1
                self.stats.unsalvaged_splits += 1
                return
        shutil.rmtree(partial)
        self.stats.salvaged_messages += len(messages)
        self._finish(copy, name=partial.name)

    def _report_crash(self, partial: Path, messages: list) -> None:
        """What the crash cost `partial`: its progress record against its complete chunks."""
        lost = span_s = None
        with contextlib.suppress(OSError, struct.error):
            first_ns, newest_ns, written = _PROGRESS.unpack(
                (partial / PROGRESS_FILE).read_bytes()[: _PROGRESS.size]
            )
            kept_ns = max((m[2] for m in messages), default=first_ns)
            lost = max(0, written - len(messages))
            span_s = max(0, newest_ns - kept_ns) / 1e9 if lost else 0.0
            self.stats.crash_lost_messages += lost
            self.stats.crash_lost_s += span_s
        self.stats.crashes.append(CrashReport(partial.name, len(messages), lost, span_s))

    def _write_copy(self, path: Path, messages: list) -> None:
        # rosbags: half a second of imports, paid only to salvage a crashed split
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_JAZZY)
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.set_custom_data(OWNER_KEY, self.prefix)
        conns: dict[str, object] = {}
        with writer:
            for topic, msgtype, stamp_ns, data in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(conns[topic], stamp_ns, data)
        # rosbags names the file after the folder: give it the split's own name
        (mcap,) = path.glob("*.mcap")
        mcap.rename(path / (path.name.removesuffix(_SALVAGE) + ".mcap"))
        meta = path / "metadata.yaml"
        meta.write_text(meta.read_text().replace(path.name, path.name.removesuffix(_SALVAGE)))


def _lock_directory(directory: Path):
    """Hold an exclusive flock on directory/LOCK_FILE, or refuse naming who holds it."""
    path = directory / LOCK_FILE
    handle = path.open("a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "?"
        handle.close()
        raise ParameterError(
            f"directory {directory}: in use by another recorder (pid {holder}, lock {path}); "
            "give each recorder its own directory"
        ) from None
    with contextlib.suppress(OSError):  # no space for the pid: the lock holds all the same
        handle.truncate(0)
        handle.write(str(os.getpid()))
        handle.flush()
    return handle


def read_mcap_prefix(path: str | Path) -> list[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log time ns, data) of every message in the complete chunks of an mcap
    file that may be cut short (no summary or footer, a torn last record), in file order."""
    data = Path(path).read_bytes()
    if not data.startswith(_MCAP_MAGIC):
        raise BagError(f"{path}: not an mcap file (bad magic)")
    pos, schemas, channels, out = len(_MCAP_MAGIC), {}, {}, []
    while pos + 9 <= len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        body = data[pos + 9 : pos + 9 + length]
        if len(body) < length:
            break  # torn last record
        pos += 9 + length
        if op != 0x06:
            continue  # rosbags puts schemas, channels and messages inside chunks
        # chunk: start, end, uncompressed size, crc, compression, compressed size, records
        size = struct.unpack_from("<Q", body, 16)[0]
        (n,) = struct.unpack_from("<I", body, 28)
        compression = body[32 : 32 + n].decode()
        (csize,) = struct.unpack_from("<Q", body, 32 + n)
        payload = body[40 + n : 40 + n + csize]
        try:
            records = zstd.decompress(payload) if compression == "zstd" else payload
        except Exception:  # a torn chunk ends the usable prefix
            break
        if len(records) != size:
            break
        _chunk_messages(records, schemas, channels, out)
    return out


def _chunk_messages(records: bytes, schemas: dict, channels: dict, out: list) -> None:
    pos = 0
    while pos + 9 <= len(records):
        op, length = records[pos], struct.unpack_from("<Q", records, pos + 1)[0]
        body = records[pos + 9 : pos + 9 + length]
        pos += 9 + length
        if op == 0x03:  # schema: id, name, encoding, data
            sid, n = struct.unpack_from("<HI", body, 0)
            schemas[sid] = body[6 : 6 + n].decode()
        elif op == 0x04:  # channel: id, schema id, topic, ...
            cid, sid, n = struct.unpack_from("<HHI", body, 0)
            channels[cid] = (body[8 : 8 + n].decode(), schemas.get(sid, ""))
        elif op == 0x05:  # message: channel, sequence, log time, publish time, data
            cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
            topic, msgtype = channels[cid]
            out.append((topic, msgtype, log_time, bytes(body[22:])))


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
