"""The study's rows on disk: the CSV ``make compare`` writes (``docs/EXPERIMENT-A.csv``) and
``vismem report --study`` reads back, with each column's type.

Floats are written exactly (``repr``: read back, they are the numbers the runs measured, so
the report's intervals are ``make compare``'s to the last digit), ``nan`` for a measure a
failed run does not have, an empty ``threshold`` for a run outside the sweep; a file
written with fewer digits (6 significant ones, before) reads as well, and its bootstrap
bounds can differ from the in-memory ones in the third decimal. Read back to the types the
analysis computes with. A file that is not such a CSV is refused as :class:`BadInput`,
naming the file and what is wrong with it, before anything is written.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from vismem.errors import BadInput

#: column → type, in the file's order; ``threshold`` is an int or empty
COLUMNS: dict[str, type] = {
    "batch": str, "task": str, "seed": int, "n_images": int, "label": str, "method": str,
    "threshold": int, "profile": str, "robot": str, "converged": bool, "reason": str,
    "steps": int, "time_s": float, "pp_path_px": float, "pp_true_px": float,
    "path_3d_m": float, "rotation_deg": float, "max_tilt_deg": float, "min_visible": int,
    "blind_steps": int, "handover_mm": float, "handover_deg": float, "handover_step": int,
    "to_views_px": float, "final_error_mm": float, "final_error_deg": float, "wall_s": float,
}  # fmt: skip
#: the columns that may be empty: the threshold of a run outside the sweep (None), and every
#: measure (NaN)
OPTIONAL = {"threshold"} | {k for k, t in COLUMNS.items() if t is float}
#: where csv.DictReader puts the cells of a row longer than the header
_EXTRA = "\0extra"
WHAT = "the rows of experiment A that `make compare` writes (docs/EXPERIMENT-A.csv)"


def write_csv(path: Path, rows: list[dict]) -> None:
    """``rows`` to ``path`` (atomically), in :data:`COLUMNS`' order."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in r.items()})
    tmp.replace(path)


def _cell(text: str, kind: type, column: str):
    """One cell as ``kind``; ValueError says what was expected."""
    text = text.strip()
    if text == "" and column in OPTIONAL:
        return None if kind is int else math.nan
    if kind is bool:
        if text.lower() in ("true", "false"):
            return text.lower() == "true"
        raise ValueError("expected True or False")
    if kind is int:
        try:
            return int(text)
        except ValueError:
            raise ValueError("expected an integer") from None
    if kind is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError("expected a number (nan or empty for none)") from None
    return text


def read_csv(path: Path) -> list[dict]:
    """The rows of ``path``, typed as :data:`COLUMNS` says (extra columns are kept as text);
    :class:`BadInput` naming the file and the problem if it is not such a CSV."""
    path = Path(path)

    def bad(problem: str) -> BadInput:
        return BadInput(f"{path}: {problem}; --study expects {WHAT}.")

    if not path.is_file():
        raise bad("no such file" if not path.exists() else "not a file")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f, restkey=_EXTRA)
            header = reader.fieldnames or []
            if not header:
                raise bad("the file is empty")
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                if len(missing) > 6:  # another file altogether: a few names say enough
                    raise bad(
                        f"the header lacks {len(missing)} of the {len(COLUMNS)} columns "
                        f"({', '.join(missing[:4])}, …)"
                    )
                what = "the column" if len(missing) == 1 else "the columns"
                raise bad(f"the header lacks {what} {', '.join(missing)}")
            rows = []
            for raw in reader:
                line = reader.line_num
                if _EXTRA in raw or None in raw.values():
                    n = sum(v is not None for k, v in raw.items() if k != _EXTRA)
                    n += len(raw.get(_EXTRA, []))
                    raise bad(f"line {line} has {n} fields, the header {len(header)}")
                row = dict(raw)
                for c, kind in COLUMNS.items():
                    try:
                        row[c] = _cell(raw[c], kind, c)
                    except ValueError as e:
                        raise bad(f"line {line}, column {c}: {raw[c]!r}: {e}") from None
                rows.append(row)
    except UnicodeDecodeError:
        raise bad("not UTF-8 text") from None
    except csv.Error as e:
        raise bad(f"not a readable CSV ({e})") from None
    if not rows:
        raise bad("a header without rows")
    return rows
