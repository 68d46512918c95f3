"""Files: control-point / object-point / pixel CSVs (docs contract) and atomic writes.

CSV rules: a header row; columns in any order; extra columns ignored; blank lines and lines starting
with '#' skipped; ``id`` a unique non-empty string. Reading is strict: every problem raises
:class:`~panok_cv.errors.FileFormatError` naming the file, the row (1-based line number) and column.
"""
import csv
import io
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FileFormatError

MAX_CSV_BYTES = 512 * 1024 * 1024


@dataclass
class PointTable:
    """Rows of a points CSV: ids (N,) and the numeric columns asked for, each (N,) float64."""
    path: str
    ids: list
    columns: dict
    lines: list  # the file line number of each row, for messages

    def array(self, *names):
        return np.column_stack([self.columns[n] for n in names])

    def __len__(self):
        return len(self.ids)


def _read_text(path):
    p = Path(path)
    if not p.exists():
        raise FileFormatError(f"{p}: no such file")
    if p.is_dir():
        raise FileFormatError(f"{p}: is a folder, expected a CSV file")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise FileFormatError(f"{p}: cannot be read ({e.strerror})") from None
    if len(raw) > MAX_CSV_BYTES:
        raise FileFormatError(f"{p}: {len(raw)} bytes is more than a points CSV can be ({MAX_CSV_BYTES})")
    if b"\x00" in raw:
        raise FileFormatError(f"{p}: is a binary file (NUL bytes), expected a UTF-8 CSV text file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise FileFormatError(f"{p}: is not UTF-8 text (byte {e.start}), expected a UTF-8 CSV file") from None
    return text


def read_points_csv(path, required, optional=(), allow_blank=(), what="points"):
    """Read a CSV with an ``id`` column and the numeric columns ``required`` (all finite).

    ``optional`` columns are read if present. Columns in ``allow_blank`` may be empty in a row (NaN).
    """
    text = _read_text(path)
    rows = []
    for lineno, line in enumerate(io.StringIO(text, newline=None).read().splitlines(), start=1):
        if line.strip() == "" or line.lstrip().startswith("#"):
            continue
        rows.append((lineno, line))
    if not rows:
        raise FileFormatError(f"{path}: is empty, expected a header row 'id,{','.join(required)}' and {what}")
    reader = csv.reader([r[1] for r in rows])
    try:
        table = list(reader)
    except csv.Error as e:
        raise FileFormatError(f"{path}: is not valid CSV ({e})") from None
    # header names match in any case (ID,x,y,z,U,V); the names asked for are the canonical ones
    canonical = {c.lower(): c for c in ("id",) + tuple(required) + tuple(optional)}
    header = [h.strip() for h in table[0]]
    cols = {}
    for j, h in enumerate(header):
        name = canonical.get(h.lower(), h)
        if name in cols and name in canonical.values():
            raise FileFormatError(f"{path}, line {rows[0][0]}: column '{h}' appears twice in the header")
        cols.setdefault(name, j)
    missing = [c for c in ("id",) + tuple(required) if c not in cols]
    if missing:
        hint = ""
        if len(header) == 1 and ";" in header[0]:
            hint = " (the file looks semicolon-separated: use commas)"
        elif len(header) == 1 and "\t" in table[0][0]:
            hint = " (the file looks tab-separated: use commas)"
        raise FileFormatError(f"{path}, line {rows[0][0]}: missing column(s) {', '.join(missing)}; "
                              f"expected a header with id,{','.join(required)}, got {','.join(header) or '(empty)'}"
                              f"{hint}")
    if len(table) < 2:
        raise FileFormatError(f"{path}: has a header but no {what} rows")
    wanted = list(required) + [c for c in optional if c in cols]
    ids, lines, values = [], [], {c: [] for c in wanted}
    seen = {}
    for (lineno, _), row in zip(rows[1:], table[1:]):
        if len(row) < len(header):
            raise FileFormatError(f"{path}, line {lineno}: {len(row)} fields, expected {len(header)} as in the header")
        pid = row[cols["id"]].strip()
        if pid == "":
            raise FileFormatError(f"{path}, line {lineno}, column id: empty id, expected a unique string")
        if pid in seen:
            raise FileFormatError(f"{path}, line {lineno}, column id: duplicate id '{pid}' (first on line {seen[pid]})")
        seen[pid] = lineno
        for c in wanted:
            field = row[cols[c]].strip()
            if field == "" and c in allow_blank:
                values[c].append(math.nan)
                continue
            try:
                x = float(field)
            except ValueError:
                shown = field if len(field) <= 40 else field[:37] + "..."
                raise FileFormatError(f"{path}, line {lineno}, column {c}: expected a number, got '{shown}'") from None
            if not math.isfinite(x):
                raise FileFormatError(f"{path}, line {lineno}, column {c}: expected a finite number, got '{field}'")
            values[c].append(x)
        ids.append(pid)
        lines.append(lineno)
    return PointTable(str(path), ids, {c: np.array(v, dtype=np.float64) for c, v in values.items()}, lines)


def _first_existing_parent_is_a_file(p):
    for parent in p.parents:
        if parent.exists():
            return parent if not parent.is_dir() else None
    return None


def check_output_file(path):
    """The one rule for output files (-o FILE): missing folders are created when the file is written;
    a path that is an existing folder, or under a file, is refused. Checked before any work is done."""
    p = Path(path)
    if p.is_dir():
        raise FileFormatError(f"{p}: is a folder, expected a file path to write")
    blocker = _first_existing_parent_is_a_file(p)
    if blocker is not None:
        raise FileFormatError(f"{p}: cannot be written, {blocker} is a file, not a folder")
    return p


def check_output_folder(path):
    """The rule for output folders (-o DIR): created if missing; an existing file there is refused."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise FileFormatError(f"{p}: is a file, expected a folder to write into")
    blocker = _first_existing_parent_is_a_file(p)
    if blocker is not None:
        raise FileFormatError(f"{p}: cannot be created, {blocker} is a file, not a folder")
    return p


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    An existing file at ``path`` survives any failure; no half-written file is ever left.
    """
    p = check_output_file(path)
    folder = p.parent if str(p.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FileFormatError(f"{p}: cannot create the folder {folder} ({e.strerror})") from None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise FileFormatError(f"{p}: cannot write in {folder} ({e.strerror})") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        mode = p.stat().st_mode & 0o777 if p.exists() else 0o666 & ~_umask()
        os.chmod(tmp, mode)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _umask():
    u = os.umask(0)
    os.umask(u)
    return u


def atomic_write_text(path, text):
    atomic_write_bytes(path, text.encode("utf-8"))


def format_float(x, decimals=None):
    """Shortest round-trip repr of a float, or ``decimals`` fixed decimals; '' for NaN (a point a model
    cannot project)."""
    if not math.isfinite(x):
        return ""
    return repr(float(x)) if decimals is None else f"{float(x):.{decimals}f}"


def points_csv_text(header, ids, columns, extra_comment=None, decimals=None):
    """CSV text: header, one row per id; columns (N, k) floats, NaN written as empty. decimals: None (the
    shortest round-trip repr), a number of fixed decimals, or one such number per column (0: integers)."""
    out = io.StringIO()
    if extra_comment:
        for line in extra_comment.splitlines():
            out.write(f"# {line}\n")
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    cols = np.asarray(columns, dtype=np.float64)
    per_column = decimals if isinstance(decimals, (list, tuple)) else [decimals] * cols.shape[1]
    for pid, row in zip(ids, cols):
        w.writerow([pid] + [format_float(v, d) for v, d in zip(row, per_column)])
    return out.getvalue()


def write_points_csv(path, header, ids, columns, extra_comment=None, decimals=None):
    atomic_write_text(path, points_csv_text(header, ids, columns, extra_comment, decimals))


def rounded(obj, decimals):
    """``obj`` (JSON-ready: dicts, lists, numbers) with every float rounded to ``decimals`` decimals."""
    if isinstance(obj, float):
        return round(obj, decimals)
    if isinstance(obj, dict):
        return {k: rounded(v, decimals) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, decimals) for v in obj]
    return obj


def json_text(obj):
    """Deterministic JSON: sorted keys, fixed separators, floats as shortest repr, newline at the end."""
    return json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n"
