"""The clip table: DuckDB over the build's shard files, only the small columns (never the frame
arrays), loaded once into an in-memory table; filter, search, sort and page queries on it.

Every value from a request is a bound parameter; the only SQL text that varies is chosen from
the constants below (filter columns, sort keys), never taken from a request."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

from animgan.web.viewer.dataset import Build

# the columns the table holds (small ones: strings, numbers, short lists)
COLUMNS = (
    "seq_id",
    "source",
    "dataset",
    "source_path",
    "source_sha256",
    "label",
    "style",
    "subject",
    "split",
    "kind",
    "derived_from",
    "operator",
    "n_frames",
    "fps",
    "source_fps",
    "start_time",
    "clip_index",
    "n_clips_in_take",
    "track",
    "group_id",
    "text",
    "tags",
)
# the columns a request may filter on (any of several values each)
FILTERS = ("source", "dataset", "label", "style", "subject", "split", "kind", "operator")
# a request's sort key -> the SQL expression it sorts by
SORTS = {
    "source": "source",
    "dataset": "dataset",
    "source_path": "source_path",
    "label": "label",
    "style": "style",
    "subject": "subject",
    "split": "split",
    "kind": "kind",
    "operator": "operator",
    "duration": "duration",
    "n_frames": "n_frames",
    "seq_id": "seq_id",
}
NONE = ""  # the filter value that selects a missing (null) label, style, ...
MAX_PAGE = 500
MAX_WORDS = 8
# what the search looks in: labels, captions (`text`), tags and file names, lower-cased once
HAYSTACK = (
    "lower(concat_ws(' ', label, style, subject, operator, source_path, "
    "array_to_string(text, ' '), array_to_string(tags, ' ')))"
)
# the row fields a page sends (the table's columns less the hashes and long lists)
ROW_FIELDS = (
    "seq_id",
    "source",
    "dataset",
    "source_path",
    "label",
    "style",
    "subject",
    "split",
    "kind",
    "operator",
    "n_frames",
    "fps",
    "duration",
    "derived_from",
    "text",
)


@dataclass(frozen=True)
class Query:
    filters: dict[str, tuple[str, ...]] = field(default_factory=dict)  # FILTERS column -> any of these values
    search: str = ""  # words, all of which must occur
    min_s: float | None = None  # duration bounds, seconds
    max_s: float | None = None
    sort: str = "source_path"  # a SORTS key
    descending: bool = False
    page: int = 0
    size: int = 50


@dataclass(frozen=True)
class Page:
    total: int
    page: int
    size: int
    rows: list[dict]


def where_clause(q: Query) -> tuple[str, list]:
    """The WHERE text (from constants only) and its parameters (the request's values)."""
    parts: list[str] = []
    params: list = []
    for col in FILTERS:
        values = q.filters.get(col)
        if not values:
            continue
        given = [v for v in values if v != NONE]
        either = []
        if given:
            either.append(f"{col} IN ({', '.join('?' * len(given))})")
            params += given
        if NONE in values:
            either.append(f"{col} IS NULL")
        parts.append("(" + " OR ".join(either) + ")")
    for word in q.search.lower().split()[:MAX_WORDS]:
        parts.append("strpos(haystack, ?) > 0")
        params.append(word)
    if q.min_s is not None:
        parts.append("duration >= ?")
        params.append(float(q.min_s))
    if q.max_s is not None:
        parts.append("duration <= ?")
        params.append(float(q.max_s))
    return (" WHERE " + " AND ".join(parts)) if parts else "", params


class Catalogue:
    """The build's clips in DuckDB: one row per seq_id (the ingest shards' copy first, as the
    trainer's reader keeps it), with the shard file and row that hold its frames."""

    def __init__(self, build: Build):
        import duckdb

        self.con = duckdb.connect(":memory:")
        self.lock = threading.Lock()  # one connection; queries are milliseconds
        self.files = [str(f) for f in build.files]
        order = {str(f): k for k, f in enumerate(build.files)}  # file -> its place (ingest first)
        self.con.execute("CREATE TABLE file_order (filename VARCHAR, ord INTEGER)")
        self.con.executemany("INSERT INTO file_order VALUES (?, ?)", list(order.items()))
        cols = ", ".join(COLUMNS)
        select = f"SELECT {cols}, n_frames / fps AS duration, {HAYSTACK} AS haystack"
        if self.files:
            self.con.execute(
                f"""CREATE TABLE clips AS {select}, filename, file_row_number AS row
                FROM read_parquet($files, filename = true, file_row_number = true, union_by_name = true)
                JOIN file_order USING (filename)
                QUALIFY row_number() OVER (PARTITION BY seq_id ORDER BY ord, file_row_number) = 1""",
                {"files": self.files},
            )
        else:  # a build whose every input failed lists no shard: an empty table of the same columns
            from animgan.schemas.shards import SCHEMA

            self.con.register("no_shards", SCHEMA.empty_table().select(list(COLUMNS)))
            self.con.execute(
                f"CREATE TABLE clips AS {select}, NULL::VARCHAR AS filename, NULL::BIGINT AS row FROM no_shards"
            )
        self.total = self._scalar("SELECT count(*) FROM clips")

    def _fetch(self, sql: str, params: list | None = None) -> list[dict]:
        with self.lock:
            cur = self.con.execute(sql, params or [])
            names = [d[0] for d in cur.description]
            return [dict(zip(names, r)) for r in cur.fetchall()]

    def _scalar(self, sql: str, params: list | None = None):
        with self.lock:
            row = self.con.execute(sql, params or []).fetchone()
        return row[0] if row else None

    def query(self, q: Query) -> Page:
        if q.sort not in SORTS:
            raise ValueError(f"cannot sort by {q.sort!r}: one of {', '.join(SORTS)}")
        size = max(1, min(int(q.size), MAX_PAGE))
        page = max(0, int(q.page))
        where, params = where_clause(q)
        total = int(self._scalar(f"SELECT count(*) FROM clips{where}", params))
        order = f"{SORTS[q.sort]} {'DESC' if q.descending else 'ASC'} NULLS LAST, seq_id"
        rows = self._fetch(
            f"SELECT {', '.join(ROW_FIELDS)} FROM clips{where} ORDER BY {order} LIMIT ? OFFSET ?",
            [*params, size, page * size],
        )
        return Page(total, page, size, rows)

    def facets(self, q: Query | None = None, limit: int = 1000) -> dict[str, list[list]]:
        """Each filter column's values with their clip counts, most frequent first (NONE: null).

        With a query, the counts are those of the clips matching it less the column's own filter
        (the faceted-search rule: "walk (30)" is what picking walk shows with the other filters
        as they are, and the other labels stay choosable)."""
        out = {}
        for col in FILTERS:
            others = Query() if q is None else replace(q, filters={k: v for k, v in q.filters.items() if k != col})
            where, params = where_clause(others)
            rows = self._fetch(
                f"SELECT coalesce({col}, ?) AS v, count(*) AS n FROM clips{where} GROUP BY ALL ORDER BY n DESC, v LIMIT ?",
                [NONE, *params, limit],
            )
            out[col] = [[r["v"], r["n"]] for r in rows]
        return out

    def matching(self, q: Query, ids: list[str]) -> list[str]:
        """Those of `ids` that match the query's filters and search (the page asks whether the
        clips on its stage are still among the rows)."""
        if not ids:
            return []
        where, params = where_clause(q)
        keep = f"seq_id IN ({', '.join('?' * len(ids))})"
        where = f"{where} AND {keep}" if where else f" WHERE {keep}"
        return [r["seq_id"] for r in self._fetch(f"SELECT seq_id FROM clips{where}", [*params, *ids])]

    def durations(self) -> tuple[float, float]:
        with self.lock:
            row = self.con.execute("SELECT min(duration), max(duration) FROM clips").fetchone()
        return (float(row[0] or 0.0), float(row[1] or 0.0)) if row else (0.0, 0.0)

    def get(self, seq_id: str) -> dict | None:
        """Every small column of one clip, with the shard file and row holding its frames."""
        rows = self._fetch("SELECT * EXCLUDE (haystack) FROM clips WHERE seq_id = ?", [seq_id])
        return rows[0] if rows else None

    def brief(self, ids: list[str]) -> dict[str, dict]:
        """A few fields of each of `ids` that is in the build (lineage links)."""
        if not ids:
            return {}
        rows = self._fetch(
            f"SELECT seq_id, label, style, kind, operator, split, duration, source_path FROM clips "
            f"WHERE seq_id IN ({', '.join('?' * len(ids))})",
            list(ids),
        )
        return {r["seq_id"]: r for r in rows}

    def children(self, seq_id: str, limit: int = 200) -> list[dict]:
        """The clips made from this one (its seq_id in their derived_from)."""
        return self._fetch(
            "SELECT seq_id, label, style, kind, operator, split, duration FROM clips "
            "WHERE list_contains(derived_from, ?) ORDER BY kind, operator, seq_id LIMIT ?",
            [seq_id, limit],
        )

    def location(self, seq_id: str) -> tuple[Path, int] | None:
        with self.lock:
            row = self.con.execute("SELECT filename, row FROM clips WHERE seq_id = ?", [seq_id]).fetchone()
        return (Path(row[0]), int(row[1])) if row else None
