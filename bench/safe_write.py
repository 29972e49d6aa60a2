"""Writing run folders' and reports' files: each one through a new temporary file beside it
and a rename, so a reader never sees half a file and a symbolic link in the output folder is
replaced, never written through (its target stays as it is)."""

from __future__ import annotations

import contextlib
import io
import os
import secrets
from pathlib import Path
from typing import Any

from btbench.errors import SpecError


def real_dir(path: Path) -> Path:
    """`path` as a real directory: a symbolic link (or a file) there is removed, not followed,
    and a directory made in its place."""
    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        path.unlink()
    path.mkdir(exist_ok=True)
    return path


def write_bytes(path: Path, data: bytes) -> Path:
    """Write `path` through a temporary file created exclusively in its folder (never an
    existing file or link) and `os.replace`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    try:
        with os.fdopen(os.open(tmp, flags, 0o666), "wb") as file:
            file.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise SpecError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from exc
    return path


def write_text(path: Path, text: str) -> Path:
    return write_bytes(path, text.encode())


def save_figure(fig: Any, path: Path, dpi: int) -> Path:
    """Render the matplotlib figure `fig` in memory (format from the suffix; a PDF without its
    creation date), close it, and write it to `path`."""
    import matplotlib.pyplot as plt  # only reports draw; run processes never load it here

    buffer = io.BytesIO()
    kind = Path(path).suffix.lstrip(".") or "png"
    # No creation date in a PDF: the same figure gives the same bytes.
    metadata = {"CreationDate": None} if kind == "pdf" else None
    try:
        fig.savefig(buffer, format=kind, dpi=dpi, metadata=metadata)
    finally:
        plt.close(fig)
    return write_bytes(path, buffer.getvalue())
