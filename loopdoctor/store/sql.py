"""The SQL the writer runs: inserts of buffered rows, and the cut back to a checkpoint."""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from itertools import groupby
from typing import Any

from loopdoctor.store import codec

__all__ = [
    "END_EXPERIMENT",
    "INSERT_ACTION",
    "INSERT_CHART_RECORD",
    "INSERT_EVENT",
    "INSERT_EXPERIMENT",
    "INSERT_SAMPLE",
    "SAVE_CHART",
    "SET_META",
    "rewind",
]

INSERT_SAMPLE = (
    "INSERT INTO samples (k, t, y, r, u, valve_position, mode, status)"
    " VALUES (?, ?, ?, ?, ?, ?, ?, ?)"
)
INSERT_CHART_RECORD = (
    "INSERT INTO chart_records (k, t, chart, fired, activated, deactivated)"
    " VALUES (?, ?, ?, ?, ?, ?)"
)
INSERT_EXPERIMENT = (
    "INSERT INTO experiments (id, kind, k_start, t_start, params, status)"
    " VALUES (?, ?, ?, ?, ?, 'running')"
)
END_EXPERIMENT = (
    "UPDATE experiments SET k_end = ?, t_end = ?, status = ?, result = ?, reason = ? WHERE id = ?"
)
INSERT_ACTION = (
    "INSERT INTO actions (k, t, who, origin, action, detail, wall_time)"
    " VALUES (?, ?, ?, ?, ?, ?, ?)"
)
INSERT_EVENT = "INSERT INTO events (k, t, kind, detail) VALUES (?, ?, ?, ?)"
SAVE_CHART = "INSERT OR REPLACE INTO charts (name, structure, svg) VALUES (?, ?, ?)"
SET_META = "INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)"


def rewind(conn: sqlite3.Connection, k: int) -> dict[str, int]:
    """Remove what was recorded after sample ``k``; experiments ended after it run again.

    Runs inside the caller's transaction; returns how many rows of each kind went.
    """
    removed: dict[str, int] = {}
    for table in ("samples", "chart_records", "actions", "events"):
        removed[table] = conn.execute(f"DELETE FROM {table} WHERE k > ?", (k,)).rowcount
    removed["experiments"] = conn.execute(
        "DELETE FROM experiments WHERE k_start > ?", (k,)
    ).rowcount
    removed["experiment_ends"] = conn.execute(
        "UPDATE experiments SET k_end = NULL, t_end = NULL, status = 'running',"
        " result = NULL, reason = NULL WHERE k_end > ?",
        (k,),
    ).rowcount
    return removed


def rewind_and_note(
    conn: sqlite3.Connection, k: int, t: float, kind: str, detail: dict[str, Any]
) -> None:
    """In one ``BEGIN IMMEDIATE`` transaction: :func:`rewind` to sample ``k`` and record
    an event ``kind`` at (k, t) whose detail says what went (rolled back on any error)."""
    with immediate(conn):
        removed = rewind(conn, k)
        note = {"checkpoint_k": k, **detail, "removed": removed}
        conn.execute(INSERT_EVENT, (k, t, kind, codec.dumps(note)))


@contextlib.contextmanager
def immediate(conn: sqlite3.Connection) -> Iterator[None]:
    """A ``BEGIN IMMEDIATE`` write transaction: committed at the end, rolled back on any error."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise


def write_rows(
    conn: sqlite3.Connection,
    samples: list[tuple[Any, ...]],
    ops: list[tuple[str, tuple[Any, ...]]],
) -> None:
    """Insert buffered samples, then buffered statements in order (runs of one statement
    as one ``executemany``)."""
    if samples:
        conn.executemany(INSERT_SAMPLE, samples)
    for sql, group in groupby(ops, key=lambda op: op[0]):
        conn.executemany(sql, [row for _, row in group])


@dataclass(frozen=True, slots=True)
class WriterState:
    """What a writer needs to go on recording in an existing file."""

    last_k: int
    next_experiment_id: int
    running_experiments: frozenset[int]
    finished: bool


def writer_state(conn: sqlite3.Connection) -> WriterState:
    """The newest sample, the next experiment id, the running experiments, finished or not."""
    last_k = conn.execute("SELECT COALESCE(MAX(k), -1) FROM samples").fetchone()[0]
    next_id = conn.execute("SELECT COALESCE(MAX(id), 0) FROM experiments").fetchone()[0] + 1
    running = frozenset(
        r[0] for r in conn.execute("SELECT id FROM experiments WHERE status = 'running'")
    )
    finished = conn.execute("SELECT 1 FROM meta WHERE key = 'outcome'").fetchone() is not None
    return WriterState(int(last_k), int(next_id), running, finished)
