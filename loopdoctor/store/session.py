"""The session store: one SQLite file per run, one writer, a consistent prefix after a crash.

Design (the model is datasette's ``database.py``: one writer, ``BEGIN
IMMEDIATE`` per write transaction, WAL so that readers never block it):

- Every ``append_*``/``record_*``/``begin_``/``end_experiment`` call is
  buffered in memory (a tuple appended to a list: about a microsecond).
- :meth:`SessionStore.checkpoint` writes all of the buffer and the runtime's
  state blob in ONE transaction.  After a kill -9 the file therefore holds
  exactly what was recorded up to some checkpoint: a consistent prefix.
- :meth:`SessionStore.close` (and leaving the ``with`` block, even on an
  exception) and :meth:`SessionStore.finish` write whatever is still buffered,
  so nothing is lost on a normal exit or an exception.
- :meth:`SessionStore.resume` opens an unfinished session for writing and
  cuts it back to its last checkpoint (rows after it, which only a close
  without a final checkpoint can leave, are removed and counted in a
  ``session_resumed`` event), so the runtime restores that state and records
  again from ``checkpoint.k + 1`` without recording any sample twice.
- A lock row (pid, host, process start) refuses a second writer; a row left
  by a killed process is taken over (``loopdoctor.store.lock``).

Files are created under a temporary name and renamed, so a kill during
:meth:`SessionStore.create` leaves either no file or a complete empty session.
Every problem with a file (missing, empty, not SQLite, another program's
database, corrupt, truncated, newer schema, locked) is one
:class:`~loopdoctor.errors.StoreError` with a message for a person.  Wrong
use of the API by the program (a sample index that does not increase, an
unknown experiment) is a ``ValueError``.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any
from urllib.parse import quote

from loopdoctor import __version__
from loopdoctor.errors import StoreError
from loopdoctor.store import codec
from loopdoctor.store.files import (
    check_header,
    create_file,
    describe,
    identify,
    migrated_copy,
    open_writer,
    quick_check,
)
from loopdoctor.store.lock import WriterIdentity
from loopdoctor.store.reading import RESUMED_EVENT, SessionReader
from loopdoctor.store.records import EXPERIMENT_STATUSES, Checkpoint, SampleLike
from loopdoctor.store.schema import SCHEMA_VERSION
from loopdoctor.store.sql import (
    END_EXPERIMENT,
    INSERT_ACTION,
    INSERT_CHART_RECORD,
    INSERT_EVENT,
    INSERT_EXPERIMENT,
    SAVE_CHART,
    SET_META,
    immediate,
    rewind_and_note,
    write_rows,
    writer_state,
)

__all__ = ["RESUMED_EVENT", "SessionStore"]

_Row = tuple[Any, ...]


class SessionStore(SessionReader):
    """A session file, open for reading or as its one writer.

    Make one with :meth:`create`, :meth:`open` or :meth:`resume`; use it as a
    context manager (leaving the block closes it and writes what is buffered).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "session.db"
    >>> with SessionStore.create(path, loop_text="", loop_source=None, command="demo",
    ...                          argv=[], meta={"sample_time": 1.0}) as s:
    ...     s.append_sample(0, 0.0, 14.1, float("nan"), 40.0, 40.0, "manual", "good")
    ...     s.checkpoint(0, 0.0, {"step": "noise"})
    >>> with SessionStore.open(path, readonly=True) as s:
    ...     float(s.samples().y[0])
    14.1
    """

    def __init__(
        self,
        conn: sqlite3.Connection,
        path: Path,
        *,
        writer: WriterIdentity | None,
        schema_version: int,
        wall_clock: Callable[[], float],
    ) -> None:
        self._conn = conn
        self.path = path
        self._writer = writer
        self._schema_version = schema_version
        self._wall_clock = wall_clock
        self._lock = threading.RLock()
        self._samples: list[_Row] = []
        self._ops: list[tuple[str, _Row]] = []
        self._max_buffered_k = -1
        self._closed = False
        self._finished = False
        self._writable = writer is not None
        self._last_k = -1
        self._next_experiment_id = 1
        self._running_experiments: set[int] = set()
        #: The checkpoint a :meth:`resume` restarted from (None otherwise).
        self.resumed_from: Checkpoint | None = None
        if writer is not None:
            self._load_writer_state()

    # ------------------------------------------------------------------ opening

    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        *,
        loop_text: str,
        loop_source: str | None,
        command: str,
        argv: Sequence[str],
        meta: dict[str, Any],
        overwrite: bool = False,
        wall_clock: Callable[[], float] = time.time,
    ) -> SessionStore:
        """Create a new session file and open it as its writer.

        Parameters
        ----------
        path
            The file to create (its directory is created if needed).
        loop_text, loop_source
            The loop file's text, and its path (None when it had none).
        command, argv
            The command that records (``"commission"``, ...) and its arguments.
        meta
            Free-form JSON-able description (sample time, seed, ...).
        overwrite
            Replace an existing file; without it an existing file is a ``StoreError``.
        wall_clock
            Source of wall-clock stamps (start, finish, actions), s since the epoch.
        """
        p = Path(path)
        values = {
            "app": "loopdoctor",
            "loopdoctor_version": __version__,
            "command": command,
            "argv": list(argv),
            "loop_text": loop_text,
            "loop_source": loop_source,
            "meta": meta,
            "started_at": wall_clock(),
        }
        create_file(p, [(k, codec.dumps(v)) for k, v in values.items()], overwrite=overwrite)
        return cls.open(p, wall_clock=wall_clock)

    @classmethod
    def open(
        cls,
        path: str | os.PathLike[str],
        *,
        readonly: bool = False,
        check: bool = True,
        wall_clock: Callable[[], float] = time.time,
    ) -> SessionStore:
        """Open an existing session file, for reading or as its one writer.

        A writer brings an older file up to the current schema; a reader sees an
        older file migrated in memory and leaves the file untouched.

        Parameters
        ----------
        path
            The session file.
        readonly
            Open for reading only (any number of readers, also while a writer runs).
        check
            Run SQLite's ``quick_check`` first, so a corrupt or truncated file is
            refused at once rather than part-way through a read.
        wall_clock
            Source of wall-clock stamps, s since the epoch.

        Raises
        ------
        StoreError
            The file is missing, empty, not a loopdoctor session, corrupt,
            truncated, of a newer schema, or (for a writer) being written by a
            live process.
        """
        p = Path(path)
        check_header(p)
        try:
            conn = sqlite3.connect(
                f"file:{quote(str(p.resolve()))}?mode={'ro' if readonly else 'rw'}",
                uri=True,
                isolation_level=None,
                check_same_thread=False,
                timeout=5.0,
            )
        except sqlite3.Error as exc:
            raise StoreError(f"session file {p}: cannot be opened ({exc})") from None
        try:
            version = identify(conn, p)
            if check:
                quick_check(conn, p)
            if readonly:
                conn.execute("PRAGMA query_only = 1")
                if version < SCHEMA_VERSION:
                    conn = migrated_copy(conn, version)
                return cls(conn, p, writer=None, schema_version=version, wall_clock=wall_clock)
            writer = open_writer(conn, p, version, wall_clock)
        except StoreError:
            conn.close()
            raise
        except sqlite3.Error as exc:
            conn.close()
            raise StoreError(f"session file {p}: {describe(exc)}") from None
        return cls(conn, p, writer=writer, schema_version=SCHEMA_VERSION, wall_clock=wall_clock)

    @classmethod
    def resume(
        cls,
        path: str | os.PathLike[str],
        *,
        wall_clock: Callable[[], float] = time.time,
    ) -> SessionStore:
        """Open an interrupted session as its writer, cut back to its last checkpoint.

        Rows recorded after the checkpoint (a close or an exception after the last
        checkpoint can leave some; a kill -9 cannot) are removed, and experiments
        that ended after it are running again, so the file is exactly what was
        recorded up to ``resumed_from.k`` and the runtime continues at
        ``resumed_from.k + 1``.  A ``session_resumed`` event at the checkpoint
        records the resume and what was removed.

        Raises
        ------
        StoreError
            As :meth:`open`, or the session is finished, or has no checkpoint.
        """
        store = cls.open(path, wall_clock=wall_clock)
        try:
            store._rewind_to_checkpoint()
        except BaseException:
            store.close()
            raise
        return store

    # ------------------------------------------------------------------ writing

    def append_sample(
        self,
        k: int,
        t: float,
        y: float,
        r: float,
        u: float,
        valve_position: float | None,
        mode: str,
        status: str,
    ) -> None:
        """Buffer sample ``k`` (written at the next checkpoint).

        Parameters
        ----------
        k
            Sample index; must exceed every index recorded so far.
        t
            Process time, s.
        y, r
            Process variable and setpoint, engineering units (NaN for none).
        u
            Control signal, %.
        valve_position
            True valve position, %, or None where not known.
        mode, status
            Real-time mode (``"manual"``, ``"auto"``, ``"relay"``...) and
            measurement status (``"good"``, ``"uncertain"``, ``"bad"``).
        """
        if k <= self._last_k or not self._writable:
            self._refuse_sample(k)
        self._last_k = k = int(k)
        self._max_buffered_k = k
        self._samples.append(
            (
                k,
                float(t),
                float(y),
                float(r),
                float(u),
                None if valve_position is None else float(valve_position),
                mode,
                status,
            )
        )

    def record(self, sample: SampleLike) -> None:
        """:meth:`append_sample` of a scan's sample: the store as a runtime ``Recorder``."""
        s = sample
        self.append_sample(s.k, s.t, s.y, s.r, s.u, s.valve_position, s.mode, s.status)

    def append_chart_record(
        self,
        k: int,
        t: float,
        chart: str,
        fired: Sequence[str],
        activated: Sequence[str],
        deactivated: Sequence[str],
    ) -> None:
        """Buffer one evolution of chart ``chart`` at sample ``k`` (process time ``t``, s)."""
        self._buffer(
            k,
            INSERT_CHART_RECORD,
            (
                int(k),
                float(t),
                chart,
                json.dumps(list(fired)),
                json.dumps(list(activated)),
                json.dumps(list(deactivated)),
            ),
        )

    def save_chart(self, name: str, structure_json: str, svg: str) -> None:
        """Store (or replace) chart ``name``'s structure and drawing; written at the next commit."""
        self._check_writable()
        self._ops.append((SAVE_CHART, (name, structure_json, svg)))

    def begin_experiment(
        self, kind: str, k_start: int, t_start: float, params: dict[str, Any]
    ) -> int:
        """Start an experiment at sample ``k_start`` (time ``t_start``, s); return its id."""
        if not kind:
            raise ValueError("experiment kind must be a non-empty string")
        ident = self._next_experiment_id
        self._buffer(
            k_start,
            INSERT_EXPERIMENT,
            (ident, kind, int(k_start), float(t_start), codec.dumps(params)),
        )
        self._next_experiment_id += 1
        self._running_experiments.add(ident)
        return ident

    def end_experiment(
        self,
        id: int,
        k_end: int,
        t_end: float,
        status: str,
        result: dict[str, Any] | None,
        reason: str | None,
    ) -> None:
        """End experiment ``id`` at sample ``k_end`` with ``status`` "done", "aborted" or "redo".

        Its raw data are the samples ``k_start`` .. ``k_end`` (inclusive), read from
        the samples table; ``result`` is the analysis as a JSON-able dict.
        """
        if status not in EXPERIMENT_STATUSES:
            raise ValueError(
                f"experiment status {status!r}: expected one of {', '.join(EXPERIMENT_STATUSES)}"
            )
        if id not in self._running_experiments:
            raise ValueError(f"experiment {id} is not running (never begun, or already ended)")
        self._buffer(
            k_end,
            END_EXPERIMENT,
            (
                int(k_end),
                float(t_end),
                status,
                None if result is None else codec.dumps(result),
                reason,
                id,
            ),
        )
        self._running_experiments.discard(id)

    def record_action(
        self, k: int, t: float, who: str, origin: str, action: str, detail: dict[str, Any]
    ) -> None:
        """Buffer an operator action at sample ``k`` (process time ``t``, s), with the wall time.

        ``origin`` is where it came from: ``"cli"``, ``"web"``, ``"unattended"``, ...
        """
        self._buffer(
            k,
            INSERT_ACTION,
            (int(k), float(t), who, origin, action, codec.dumps(detail), self._wall_clock()),
        )

    def record_event(self, k: int, t: float, kind: str, detail: dict[str, Any]) -> None:
        """Buffer an event (alarm, diagnosis, status change, abort, repair, link loss, ...)."""
        self._buffer(k, INSERT_EVENT, (int(k), float(t), kind, codec.dumps(detail)))

    def checkpoint(self, k: int, t: float, state: dict[str, Any]) -> None:
        """Write everything buffered and the runtime's ``state`` after sample ``k`` in one commit.

        Call it at the end of a scan: every buffered row must belong to a sample
        up to ``k``.  Only the latest checkpoint is kept.
        """
        self._check_writable()
        k = int(k)
        if self._max_buffered_k > k:
            raise ValueError(
                f"checkpoint at k={k}, but rows up to k={self._max_buffered_k} are buffered"
            )
        blob = codec.dumps(state)
        self._commit(
            [
                (
                    "INSERT OR REPLACE INTO checkpoint (id, k, t, state, wall_time)"
                    " VALUES (1, ?, ?, ?, ?)",
                    (k, float(t), blob, self._wall_clock()),
                )
            ]
        )

    def flush(self) -> None:
        """Write everything buffered now, without a checkpoint."""
        self._check_writable()
        self._commit([])

    def finish(self, outcome: str, result: dict[str, Any], process_time: float) -> None:
        """Write what is buffered, the outcome and the result; no more writes after it.

        Parameters
        ----------
        outcome
            ``"tuned"``, ``"valve_backlash"``, ``"aborted"``, ... (LOOPFILE.md).
        result
            The result document.
        process_time
            Process time the run took, s.
        """
        self._check_writable()
        if not outcome:
            raise ValueError("outcome must be a non-empty string")
        meta = {
            "outcome": outcome,
            "result": result,
            "process_time": float(process_time),
            "finished_at": self._wall_clock(),
        }
        self._commit([(SET_META, (key, codec.dumps(v))) for key, v in meta.items()])
        self._finished = True
        self._writable = False

    def close(self) -> None:
        """Write what is buffered, release the writer lock, close the file. Idempotent.

        A writer that closes while no reader is connected leaves WAL mode, so the
        session is one self-contained file (readers then create no ``-wal``/``-shm``
        files beside it); the next writer switches back to WAL.
        """
        if self._closed:
            return
        try:
            if self._writer is not None:
                with self._lock:
                    if self._samples or self._ops:
                        self._commit([])
                    self._release_lock()
                    with contextlib.suppress(sqlite3.Error):
                        self._conn.execute("PRAGMA busy_timeout = 0")
                        self._conn.execute("PRAGMA journal_mode = DELETE")
        finally:
            self._closed = True
            self._writable = False
            self._conn.close()

    def __enter__(self) -> SessionStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def k_last(self) -> int | None:
        """The largest sample index recorded (buffered included), or None."""
        return None if self._last_k < 0 else self._last_k

    # ------------------------------------------------------------------ internals

    def _refuse_sample(self, k: int) -> None:
        self._check_writable()
        raise ValueError(f"sample k={k} already recorded: the last sample is k={self._last_k}")

    def _check_writable(self) -> None:
        if self._writable:
            return
        if self._closed:
            raise ValueError(f"session {self.path} is closed")
        if self._finished:
            raise ValueError(f"session {self.path} is finished; it takes no more records")
        raise ValueError(f"session {self.path} is open read-only")

    def _buffer(self, k: int, sql: str, row: _Row) -> None:
        self._check_writable()
        if k > self._max_buffered_k:
            self._max_buffered_k = int(k)
        self._ops.append((sql, row))

    def _commit(self, extra: list[tuple[str, _Row]]) -> None:
        """One ``BEGIN IMMEDIATE`` transaction: the buffers, then ``extra``; the buffers are
        cleared only once it is committed."""
        with self._lock:
            c = self._conn
            # what is buffered now; rows appended meanwhile (another thread) stay buffered
            n_samples, n_ops = len(self._samples), len(self._ops)
            try:
                with immediate(c):
                    write_rows(c, self._samples[:n_samples], [*self._ops[:n_ops], *extra])
            except sqlite3.Error as exc:
                raise StoreError(
                    f"session file {self.path}: cannot write ({describe(exc)})"
                ) from None
            del self._samples[:n_samples]
            del self._ops[:n_ops]
            if not self._samples and not self._ops:
                self._max_buffered_k = -1

    @contextlib.contextmanager
    def _view(self) -> Iterator[sqlite3.Connection]:
        """A connection that sees the buffered rows too (written and rolled back)."""
        with self._lock:
            c = self._conn
            try:
                if self._writer is not None and not self._closed and (self._samples or self._ops):
                    c.execute("BEGIN IMMEDIATE")
                    try:
                        write_rows(c, self._samples, self._ops)
                        yield c
                    finally:
                        if c.in_transaction:
                            c.execute("ROLLBACK")
                else:
                    yield c
            except sqlite3.Error as exc:
                raise StoreError(f"session file {self.path}: {describe(exc)}") from None

    def _load_writer_state(self) -> None:
        state = writer_state(self._conn)
        self._last_k, self._next_experiment_id = state.last_k, state.next_experiment_id
        self._running_experiments = set(state.running_experiments)
        if state.finished:
            self._finished = True
            self._writable = False

    def _rewind_to_checkpoint(self) -> None:
        c = self._conn
        info = self.info()
        if info.finished:
            raise StoreError(
                f"session file {self.path}: finished with outcome {info.outcome!r}; "
                "nothing to resume"
            )
        cp = self.last_checkpoint()
        if cp is None:
            raise StoreError(
                f"session file {self.path}: interrupted before its first checkpoint; "
                "nothing to resume, start the run again"
            )
        try:
            rewind_and_note(c, cp.k, cp.t, RESUMED_EVENT, {"pid": os.getpid()})
        except sqlite3.Error as exc:
            raise StoreError(f"session file {self.path}: cannot resume ({describe(exc)})") from None
        self._load_writer_state()
        self.resumed_from = cp

    def _release_lock(self) -> None:
        assert self._writer is not None
        with contextlib.suppress(sqlite3.Error):
            self._conn.execute("DELETE FROM writer WHERE id = 1 AND pid = ?", (self._writer.pid,))
