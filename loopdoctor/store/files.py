"""Opening a session file: recognising it, checking it, migrating it, taking the writer lock."""

from __future__ import annotations

import contextlib
import os
import sqlite3
from collections.abc import Callable
from pathlib import Path

from loopdoctor.errors import ForeignDatabaseError, StoreError
from loopdoctor.store.lock import WriterIdentity, current_writer, is_alive
from loopdoctor.store.schema import APPLICATION_ID, SCHEMA_VERSION, migrate

__all__ = [
    "ForeignDatabaseError",
    "check_header",
    "create_file",
    "describe",
    "identify",
    "migrated_copy",
    "open_writer",
    "quick_check",
    "remove_session_files",
]

_SQLITE_MAGIC = b"SQLite format 3\x00"


def describe(exc: sqlite3.Error) -> str:
    text = str(exc)
    if "malformed" in text or "not a database" in text:
        return f"the file is corrupt or truncated ({text})"
    return text


def remove_session_files(p: Path) -> None:
    for q in (p, p.with_name(p.name + "-wal"), p.with_name(p.name + "-shm")):
        with contextlib.suppress(FileNotFoundError):
            q.unlink()


def check_header(p: Path) -> None:
    try:
        with p.open("rb") as f:
            head = f.read(100)
    except FileNotFoundError:
        raise StoreError(f"session file {p}: no such file") from None
    except IsADirectoryError:
        raise StoreError(f"session file {p}: is a directory, not a session file") from None
    except OSError as exc:
        raise StoreError(f"session file {p}: cannot be read ({exc.strerror or exc})") from None
    if not head:
        raise StoreError(f"session file {p}: the file is empty, not a loopdoctor session")
    if not head.startswith(_SQLITE_MAGIC):
        raise StoreError(
            f"session file {p}: not a loopdoctor session file (not a SQLite database, "
            "or its header is corrupt)"
        )
    if len(head) < 100:
        raise StoreError(f"session file {p}: truncated ({len(head)} bytes)")


def identify(conn: sqlite3.Connection, p: Path) -> int:
    app = conn.execute("PRAGMA application_id").fetchone()[0]
    version = int(conn.execute("PRAGMA user_version").fetchone()[0])
    if app != APPLICATION_ID:
        raise ForeignDatabaseError(
            f"session file {p}: not a loopdoctor session file (a SQLite database of another "
            f"program, application id {app:#x})"
        )
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"session file {p}: schema version {version} is newer than this loopdoctor's "
            f"({SCHEMA_VERSION}); read it with a newer loopdoctor"
        )
    if version < 1:
        raise StoreError(f"session file {p}: schema version {version} is not a valid version")
    return version


def quick_check(conn: sqlite3.Connection, p: Path) -> None:
    rows = conn.execute("PRAGMA quick_check(5)").fetchall()
    if rows != [("ok",)]:
        first = " ".join(str(rows[0][0]).split("\n")[-1].split())[:200] if rows else "?"
        raise StoreError(f"session file {p}: the file is corrupt or truncated ({first})")


def migrated_copy(conn: sqlite3.Connection, version: int) -> sqlite3.Connection:
    """An in-memory copy of an old file brought to the current schema (the file is not touched)."""
    mem = sqlite3.connect(":memory:", isolation_level=None, check_same_thread=False)
    conn.backup(mem)
    conn.close()
    mem.execute("BEGIN")
    migrate(mem, version)
    mem.execute("COMMIT")
    mem.execute("PRAGMA query_only = 1")
    return mem


def open_writer(
    conn: sqlite3.Connection, p: Path, version: int, wall_clock: Callable[[], float]
) -> WriterIdentity:
    """WAL, the migrations and the writer lock, in one ``BEGIN IMMEDIATE`` transaction."""
    mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
    if str(mode).lower() != "wal":
        raise StoreError(f"session file {p}: cannot switch to WAL mode (got {mode})")
    conn.execute("PRAGMA synchronous = NORMAL")
    me = current_writer()
    conn.execute("BEGIN IMMEDIATE")
    try:
        if version < SCHEMA_VERSION:
            migrate(conn, version)
        row = conn.execute("SELECT pid, host, proc_start FROM writer WHERE id = 1").fetchone()
        if row is not None:
            holder = WriterIdentity(int(row[0]), str(row[1]), row[2])
            if holder.pid == me.pid and holder.host == me.host:
                raise StoreError(
                    f"session file {p}: already open for writing in this process; "
                    "a session has one writer"
                )
            if is_alive(holder):
                raise StoreError(
                    f"session file {p}: being written by process {holder.pid} on "
                    f"{holder.host}; a session has one writer (stop that process first)"
                )
        conn.execute(
            "INSERT OR REPLACE INTO writer (id, pid, host, proc_start, since)"
            " VALUES (1, ?, ?, ?, ?)",
            (me.pid, me.host, me.proc_start, wall_clock()),
        )
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise
    return me


def create_file(p: Path, meta_rows: list[tuple[str, str]], *, overwrite: bool) -> None:
    """A new session file with the schema and its meta rows, made under a temporary name
    and renamed, so that a kill leaves either no file or a complete one."""
    if p.exists() or p.is_symlink():
        if not overwrite:
            raise StoreError(
                f"session file {p} already exists; resume it (--resume), "
                "or remove it, or choose another --db"
            )
        if p.is_dir():
            raise StoreError(f"session file {p} is a directory")
        remove_session_files(p)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"session file {p}: cannot create its directory ({exc})") from None
    tmp = p.with_name(f"{p.name}.tmp-{os.getpid()}")
    remove_session_files(tmp)
    try:
        conn = sqlite3.connect(tmp, isolation_level=None)
        try:
            conn.execute("BEGIN IMMEDIATE")
            migrate(conn, 0)
            conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", meta_rows)
            conn.execute("COMMIT")
        finally:
            conn.close()
        os.replace(tmp, p)
    except (sqlite3.Error, OSError) as exc:
        remove_session_files(tmp)
        raise StoreError(f"session file {p}: cannot be created ({exc})") from None
