"""Run folders and safe writes: a killed run never leaves a half-written file.

Every file is written to a temporary name in its folder, flushed to disk and renamed over
its final name (atomic on POSIX), so a reader sees the old file or the new one, never a
part. A run folder is always a new one; an existing folder is never written into.
"""

from __future__ import annotations

import json
import os
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from iiwa_coop.errors import ConfigError

_DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def new_run_folder(base: str | os.PathLike, name: str) -> Path:
    """A fresh ``base/<name>-<timestamp>`` folder; never an existing one."""
    root = Path(base)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    try:
        root.mkdir(parents=True, exist_ok=True)
        for n in range(1000):
            folder = root / (f"{name}-{stamp}" if n == 0 else f"{name}-{stamp}-{n}")
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            return folder
    except OSError as err:
        raise ConfigError(
            "output.dir", str(base), f"expected a folder a run can be written to ({err.strerror})"
        ) from None
    raise ConfigError("output.dir", str(base), f"no free run folder name for {name}-{stamp}")


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends, then deliver the first one caught, so
    a block of writes is never cut short. Only in the main thread (elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {
        sig: signal.signal(sig, lambda signum, _: caught.append(signum))
        for sig in _DEFERRED_SIGNALS
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)
        if caught:
            signal.raise_signal(caught[0])


def _atomic(path: Path, write) -> None:
    with signals_deferred():
        _write_and_rename(path, write)


def _write_and_rename(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    _atomic(Path(path), lambda handle: handle.write(text.encode()))


def write_json(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    write_text(path, json.dumps(payload, indent=2, allow_nan=True) + "\n")


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    _atomic(Path(path), lambda handle: np.savez_compressed(handle, **arrays))
