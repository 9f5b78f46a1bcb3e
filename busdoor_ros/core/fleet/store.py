"""The fleet store: one DuckDB file, table `doors` (one row per recording and door) and table
`failures` (one row per recording that could not be analysed, with the reason).

Why DuckDB: each recording's rows go in one committed transaction (write-ahead log), so a run
killed at any point keeps every row committed before it, with no compaction or de-duplication
step of our own; the primary key (recording, door) makes re-runs idempotent; it is one file, and
pandas (`.df()`), polars (`.pl()`), Arrow and SQL users read it through the `duckdb` package
(`COPY doors TO 'doors.parquet'` when a Parquet file is wanted). One writer at a time: readers
open it read-only once the run is over.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from busdoor_ros.core.errors import BusdoorError

# (column, SQL type): units in the names, intervals are 95 % (lo, hi)
DOOR_COLUMNS = (
    ("recording", "VARCHAR NOT NULL"),  # bus/<file name>, relative to the fleet root
    ("door", "VARCHAR NOT NULL"),
    ("bus", "VARCHAR NOT NULL"),
    ("start_utc", "TIMESTAMPTZ NOT NULL"),
    ("duration_s", "DOUBLE"),
    ("f0_hz", "DOUBLE"), ("f0_lo_hz", "DOUBLE"), ("f0_hi_hz", "DOUBLE"),
    ("zeta", "DOUBLE"), ("zeta_lo", "DOUBLE"), ("zeta_hi", "DOUBLE"),
    ("delay_s", "DOUBLE"), ("delay_lo_s", "DOUBLE"), ("delay_hi_s", "DOUBLE"),
    ("quality", "VARCHAR"), ("reason", "VARCHAR"),
    ("excitation_hz", "DOUBLE"), ("rms_ms2", "DOUBLE"),
    ("gap_verdict", "VARCHAR"), ("gap_effect", "VARCHAR"),
    ("gap_before", "DOUBLE"), ("gap_after", "DOUBLE"),
    ("analyzed_utc", "TIMESTAMPTZ NOT NULL"),
)
DOOR_NAMES = tuple(name for name, _ in DOOR_COLUMNS)
_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS doors ("
    + ", ".join(f"{n} {t}" for n, t in DOOR_COLUMNS)
    + ", PRIMARY KEY (recording, door));"
    "CREATE TABLE IF NOT EXISTS failures (recording VARCHAR PRIMARY KEY, bus VARCHAR, "
    "path VARCHAR, reason VARCHAR, failed_utc TIMESTAMPTZ);"
)


class StoreError(BusdoorError):
    """The fleet store cannot be opened or is not one."""


class FleetStore:
    """Open (creating) the store at `path`; read_only for the trend and report side."""

    def __init__(self, path: str | Path, read_only: bool = False) -> None:
        import duckdb  # optional: only the fleet store needs it

        self.path = Path(path)
        if read_only and not self.path.exists():
            raise StoreError(f"{self.path}: no fleet store here (run `busdoor fleet analyze`)")
        try:
            # one thread: the client only commits a few rows at a time, the cores are the workers'
            self.con = duckdb.connect(str(self.path), read_only=read_only, config={"threads": 1})
            if not read_only:
                self.con.execute(_SCHEMA)
        except duckdb.Error as exc:
            raise StoreError(f"{self.path}: cannot open as a fleet store: {exc}") from None

    def close(self) -> None:
        self.con.close()

    def __enter__(self) -> FleetStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def analysed(self) -> set[str]:
        return {r[0] for r in self.con.execute("SELECT DISTINCT recording FROM doors").fetchall()}

    def failed(self) -> dict[str, str]:
        return dict(self.con.execute("SELECT recording, reason FROM failures").fetchall())

    def add_results(self, results) -> None:
        """Rows and failures of finished recordings (fleet.tasks.TaskResult), committed in one
        transaction: a recording is in the store with all its doors or not at all. One
        multi-row INSERT per table (DuckDB runs executemany row by row: 20-40 ms a row)."""
        import duckdb  # optional: only the fleet store needs it

        now = datetime.now(timezone.utc)
        rows = [tuple(r.get(n, now if n == "analyzed_utc" else None) for n in DOOR_NAMES)
                for res in results if res.error is None for r in res.rows]
        done = [res.key for res in results if res.error is None]
        failed = [(res.key, res.bus, res.path, res.error, now)
                  for res in results if res.error is not None]
        try:
            self._commit(rows, done, failed, "INSERT")
        except duckdb.ConstraintException:  # a row already there (never for pending keys)
            self._commit(rows, done, failed, "INSERT OR REPLACE")

    def _commit(self, rows, done, failed, verb: str) -> None:
        one = "(" + ", ".join("?" * len(DOOR_NAMES)) + ")"
        self.con.execute("BEGIN")
        try:
            if rows:
                self.con.execute(
                    f"{verb} INTO doors ({', '.join(DOOR_NAMES)}) VALUES "
                    + ", ".join([one] * len(rows)), [v for r in rows for v in r],
                )
            if done:
                self.con.execute("DELETE FROM failures WHERE recording IN ("
                                 + ", ".join("?" * len(done)) + ")", done)
            if failed:
                self.con.execute("INSERT OR REPLACE INTO failures VALUES "
                                 + ", ".join(["(?, ?, ?, ?, ?)"] * len(failed)),
                                 [v for f in failed for v in f])
            self.con.execute("COMMIT")
        except Exception:
            self.con.execute("ROLLBACK")
            raise

    def door_rows(self) -> list[dict]:
        """Every door row, ordered by bus, door and start time (dicts keyed by DOOR_NAMES)."""
        cur = self.con.execute(
            f"SELECT {', '.join(DOOR_NAMES)} FROM doors ORDER BY bus, door, start_utc"
        )
        return [dict(zip(DOOR_NAMES, r, strict=True)) for r in cur.fetchall()]

    def counts(self) -> tuple[int, int, int]:
        """(recordings with rows, door rows, failed recordings)."""
        n_rec, n_rows = self.con.execute(
            "SELECT count(DISTINCT recording), count(*) FROM doors"
        ).fetchone()
        (n_fail,) = self.con.execute("SELECT count(*) FROM failures").fetchone()
        return int(n_rec), int(n_rows), int(n_fail)
