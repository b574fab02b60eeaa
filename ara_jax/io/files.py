"""Output files, written atomically: a temporary file in the same folder, then ``os.replace``.

An interrupted run therefore never leaves a half-written file under the final name. Files are
created with the process umask (0644 under the usual umask 022), as ``open`` would create them.

Output locations are checked before any computation (``prepare_out_dir``, ``check_out_file``):
a folder is reused only if it is new, empty or written by ara-jax (it holds ``MARKER``), and an
existing file is replaced only when the user asked for it (``--force``). Every file-system
problem becomes one :class:`OutputError` line naming the option and the path.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import AraError

__all__ = [
    "MARKER",
    "OutputError",
    "os_error_text",
    "prepare_out_dir",
    "mark_out_dir",
    "check_out_file",
    "read_bytes",
    "atomic_write_bytes",
    "atomic_write_text",
    "write_json",
    "write_csv",
    "save_figure",
    "to_jsonable",
    "write_npz",
    "read_npz",
]


MARKER = ".ara-jax"
"""The empty file that marks a folder as ara-jax's output, so a later run may write into it."""

# Records that earlier versions wrote before the marker existed: a folder holding one of them
# is ara-jax's too.
_RECORDS = ("metrics.json", "manifest.json", "sweep_state.json", "tuned.json", "summary.json")


class OutputError(AraError):
    """An output or input path that cannot be used; the message names the option and the path."""


def os_error_text(e: OSError) -> str:
    """``'path': reason`` in words, for one error line."""
    reason = e.strerror or type(e).__name__
    if isinstance(e, IsADirectoryError):
        reason = "is a folder, expected a file"
    elif isinstance(e, NotADirectoryError):
        reason = "a part of this path is a file, expected a folder"
    elif isinstance(e, PermissionError):
        reason = "permission denied"
    name = e.filename if e.filename is not None else ""
    return f"'{name}': {reason}" if name else reason


def read_bytes(path: str | Path, field: str) -> bytes:
    """A user's input file; a missing file, a folder or an unreadable path is one OutputError."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{field}: '{path}' is a folder, expected a file")
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise OutputError(f"{field}: '{path}': no such file") from None
    except OSError as e:
        raise OutputError(f"{field}: {os_error_text(e)}") from None


def _is_ours(folder: Path) -> bool:
    """Whether ``folder`` is ara-jax's output folder (empty, marked, or holding a record of an
    earlier version), decided on one listing of it: the processes of a multi-process sweep
    prepare one folder at once, and a check of the marker followed by a second look at the
    folder saw, between the two, the marker another process had just made, as a stranger's
    file."""
    names = {p.name for p in folder.iterdir()}
    if not names or MARKER in names:
        return True
    return any(r in names and (folder / r).is_file() for r in _RECORDS) or any(
        n.startswith("checkpoint") and n.endswith(".npz") for n in names
    )


def mark_out_dir(path: str | Path) -> Path:
    """Create ``path`` (and parents) and mark it as ara-jax's output folder; the library's
    writers (a run, a sweep, a tuning run) call it, so that the CLI may later write there."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / MARKER).touch()
    return path


def _writable_dir(folder: Path, field: str) -> None:
    """Create ``folder`` (and parents) and check that files can be made in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{field}: cannot create the folder: {os_error_text(e)}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{field}: '{folder}': permission denied (cannot write there)")


def prepare_out_dir(path: str | Path, field: str = "--out", force: bool = False) -> Path:
    """Check (before any computation) that ``path`` can be ara-jax's output folder, create it
    and mark it. Refused, as one OutputError: an existing file; a path that cannot be created
    or written; an existing folder with other files in it, unless ``force``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{field}: '{path}' is a file, expected a folder (or a new path)")
    _writable_dir(path, field)
    if not _is_ours(path) and not force:
        raise OutputError(
            f"{field}: '{path}' holds files that ara-jax did not write; "
            "choose another folder or pass --force to write into it"
        )
    try:
        mark_out_dir(path)
    except OSError as e:
        raise OutputError(f"{field}: {os_error_text(e)}") from None
    return path


def check_out_file(path: str | Path, field: str = "--out", force: bool = False) -> Path:
    """Check (before any computation) that ``path`` may be written as a file: not a folder, its
    folder creatable and writable, and not an existing file unless ``force``."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{field}: '{path}' is a folder, expected a file name")
    if path.exists() and not force:
        raise OutputError(f"{field}: '{path}' exists; pass --force to replace it")
    _writable_dir(path.parent, field)
    return path


def _create_temp(folder: Path, name: str) -> tuple[int, str]:
    """A new temporary file beside the target, created like ``open(..., "w")`` would (mode 0666
    less the umask; ``tempfile.mkstemp`` would make it 0600)."""
    for _ in range(100):
        tmp = str(folder / f".{name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {folder / name}")


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path.parent, path.name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def write_npz(path: str | Path, arrays: dict, meta: dict | None = None) -> Path:
    """Arrays (and a JSON ``meta`` document, stored as the array ``meta``) in one ``.npz``,
    written atomically: a sweep's chunk, a tuner's checkpoint."""
    out = {k: np.asarray(v) for k, v in arrays.items()}
    if meta is not None:
        out["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **out)
    return atomic_write_bytes(path, buf.getvalue())


def read_npz(path: str | Path) -> tuple[dict, dict | None]:
    """``(arrays, meta)`` of a file :func:`write_npz` wrote (meta None if it had none)."""
    with np.load(path) as z:
        out = {k: z[k] for k in z.files}
    meta = out.pop("meta", None)
    return out, (json.loads(bytes(meta).decode()) if meta is not None else None)


def to_jsonable(x: Any) -> Any:
    """NumPy/JAX values to JSON: arrays to lists, NaN and inf to null."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        a = np.asarray(x)
        if a.dtype == bool:
            return a.tolist()
        if a.ndim == 0:
            return to_jsonable(a.item())
        return to_jsonable(a.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (np.floating,)):
        return to_jsonable(float(x))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n")


def write_csv(path: str | Path, header: list[str], rows) -> Path:
    """Write a table; ``rows`` is a 2-D array or a list of sequences (NaN written as 'nan')."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([_fmt(v) for v in row])
    return atomic_write_text(path, buf.getvalue())


def _fmt(v) -> str:
    if isinstance(v, np.float32) and math.isfinite(v):
        return str(v)  # the shortest digits that read back as this float32: 0.01, not 0.0100000007
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if math.isfinite(v) else ("nan" if math.isnan(v) else str(float(v)))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    if isinstance(v, (np.bool_, bool)):
        return "true" if v else "false"
    return str(v)


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
