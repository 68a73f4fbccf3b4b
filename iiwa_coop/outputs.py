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
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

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


class DeferredSignals:
    """While active (``with``), SIGINT and SIGTERM only mark a stop: the first one caught
    is kept in ``pending`` (its number; 0: none). :meth:`deliver` puts the handlers back and
    hands that signal to the handler that was in place, which raises there (KeyboardInterrupt
    for SIGINT by default, :class:`~iiwa_coop.errors.Terminated` for SIGTERM in the CLI);
    leaving the block delivers it too. So a stop lands where the caller chooses: between two
    control periods, after a whole file; ``delivered`` then says which signal it was. Ignored
    signals stay ignored; outside the main thread this is a no-op."""

    def __init__(self) -> None:
        self.pending = 0
        self.delivered = 0  # the signal last handed on by deliver() (0: none)
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> DeferredSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in _DEFERRED_SIGNALS:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._previous[sig] = signal.signal(sig, self._catch)
        return self

    def _catch(self, signum: int, frame: Any) -> None:
        self.pending = self.pending or signum

    def deliver(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)
        self._previous = {}
        if self.pending:
            signum, self.pending = self.pending, 0
            self.delivered = signum
            signal.raise_signal(signum)

    def __exit__(self, *exc_info: object) -> None:
        self.deliver()


def signals_deferred() -> DeferredSignals:
    """Hold SIGINT and SIGTERM over a block of writes, so that none is cut short."""
    return DeferredSignals()


def _atomic(path: Path, write: Callable[[BinaryIO], object]) -> None:
    with signals_deferred():
        _write_and_rename(path, write)


def _write_and_rename(path: Path, write: Callable[[BinaryIO], object]) -> None:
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
    _atomic(Path(path), lambda handle: np.savez_compressed(handle, allow_pickle=False, **arrays))
