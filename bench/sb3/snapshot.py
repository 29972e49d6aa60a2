"""Training snapshots: a seed group's whole training state, pickled between chunks every few
minutes, so that a run killed in mid-training (SIGKILL, a machine taken back) resumes from its
last snapshot, not from step 0, and ends bitwise as the uninterrupted run would have.

A snapshot holds the learners (networks, optimizers, replay buffers, their random streams), the
shared stream (its batched core, episodes in progress, logs) and the loop's counters. The task
and the method are not pickled: they are the ones of the resumed run (`refs`).

A snapshot resumes only the same group: the same seedless fingerprint and seeds, at the same git
sha (code that changed since would make the resumed run a mixture). Pickles run code when loaded,
so a snapshot is signed with a key kept in this user's cache folder (`BTBENCH_CACHE`, else
`~/.cache/btbench`): one written elsewhere, or altered, is not loaded. Whatever does not match is
said in one line on stderr and training starts from step 0; a batched core resumes only if it
says it can (`resumable`: its state pickles and steps on bitwise).
"""

from __future__ import annotations

import hashlib
import hmac
import io
import os
import pickle
import secrets
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cloudpickle

from btbench.safe_write import write_bytes


def every_seconds() -> float:
    """Wall time between snapshots: `BTBENCH_SNAPSHOT_SECONDS`, else 300."""
    return float(os.environ.get("BTBENCH_SNAPSHOT_SECONDS", 300.0))


_MAGIC = b"btbench-snapshot-1\n"


def _key() -> bytes:
    folder = Path(os.environ.get("BTBENCH_CACHE") or Path.home() / ".cache" / "btbench")
    path = folder / "snapshot.key"
    try:
        return path.read_bytes()
    except FileNotFoundError:
        folder.mkdir(parents=True, exist_ok=True)
        try:  # exclusive: two workers starting at once agree on one key
            with os.fdopen(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "wb") as f:
                f.write(secrets.token_bytes(32))
        except FileExistsError:
            pass
        return path.read_bytes()


class _Pickler(cloudpickle.Pickler):
    def __init__(self, file: io.BytesIO, refs: dict[str, Any]) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._ids = {id(obj): name for name, obj in refs.items()}

    def persistent_id(self, obj: Any) -> str | None:
        return self._ids.get(id(obj))


class _Unpickler(pickle.Unpickler):
    def __init__(self, file: io.BytesIO, refs: dict[str, Any]) -> None:
        super().__init__(file)
        self._refs = refs

    def persistent_load(self, pid: str) -> Any:
        return self._refs[pid]


@dataclass
class Snapshots:
    """Where one seed group's snapshot lives and what it must match (`key`: the group's
    seedless fingerprint, seeds and git sha)."""

    path: Path
    key: str
    every_seconds: float = field(default_factory=every_seconds)
    _last: float = field(default_factory=time.monotonic)

    def load(self, refs: dict[str, Any]) -> Any | None:
        """The state saved by `save`, or None (no snapshot, or one that does not match)."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None
        head, _, rest = data.partition(b"\n")
        signature, body = rest[:32], rest[32:]
        digest = hmac.new(_key(), body, hashlib.sha256).digest()
        if head + b"\n" != _MAGIC or not hmac.compare_digest(signature, digest):
            return self._ignore("not signed on this machine by this user")
        key, state = _Unpickler(io.BytesIO(body), refs).load()
        if key != self.key:
            return self._ignore("of other settings, seeds or commit")
        return state

    def _ignore(self, why: str) -> None:
        print(f"btbench: snapshot {self.path} is {why}: training from step 0", file=sys.stderr)
        return None

    def due(self) -> bool:
        return time.monotonic() - self._last >= self.every_seconds

    def save(self, state: Any, refs: dict[str, Any]) -> None:
        buffer = io.BytesIO()
        _Pickler(buffer, refs).dump((self.key, state))
        body = buffer.getvalue()
        signature = hmac.new(_key(), body, hashlib.sha256).digest()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(self.path, _MAGIC + signature + body)
        self._last = time.monotonic()

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
