"""Run folders and safe writes: a killed run never leaves a half-written file.

Every file is written to a temporary name in its folder (``.NAME.PID.XXXX.tmp``), flushed
to disk and renamed over its final name (atomic on POSIX), so a reader sees the old file or
the new one, never a part. The temporary file is removed if the write fails; one that a
``kill -9`` left behind is removed by the next run started in that base folder (its process
is gone). Files get the permissions the umask allows (0644 under umask 022). A run folder
is always a new one; an existing folder is never written into.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from iiwa_coop.errors import ConfigError

_DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def new_run_folder(base: str | os.PathLike, name: str, key: str = "output.dir") -> Path:
    """A fresh ``base/<name>-<timestamp>`` folder; never an existing one. ``~`` is
    expanded; ``key`` names ``base`` in errors. Stale temporary files that killed runs
    left in ``base``'s run folders are removed first."""
    root = Path(base).expanduser()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    try:
        root.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(root)
        for n in range(1000):
            folder = root / (f"{name}-{stamp}" if n == 0 else f"{name}-{stamp}-{n}")
            try:
                folder.mkdir(mode=0o777)
            except FileExistsError:
                continue
            return folder
    except OSError as err:
        raise ConfigError(
            key, str(base), f"expected a folder a run can be written to ({describe_os_error(err)})"
        ) from None
    raise ConfigError(key, str(base), f"no free run folder name for {name}-{stamp}")


def describe_os_error(err: OSError) -> str:
    """``No space left on device (ENOSPC)``: the reason and its errno name."""
    name = errno.errorcode.get(err.errno or 0, "")
    reason = err.strerror or type(err).__name__
    return f"{reason} ({name})" if name else reason


def remove_stale_temporaries(root: Path) -> list[Path]:
    """Remove ``.*.PID.*.tmp`` files in ``root``'s run folders whose writing process is gone
    (killed mid-write). Returns what was removed."""
    removed = []
    for tmp in root.glob("*/.*.tmp"):
        pid = _writer_pid(tmp.name)
        if pid is not None and not _alive(pid):
            try:
                tmp.unlink()
                removed.append(tmp)
            except OSError:
                continue
    return removed


def _writer_pid(name: str) -> int | None:
    parts = name.split(".")
    for part in parts[-3:-1]:  # .NAME.PID.XXXX.tmp
        if part.startswith("p") and part[1:].isdigit():
            return int(part[1:])
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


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
    prefix = f".{path.name}.p{os.getpid()}."
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp's 0600 would hide the file from others
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except OSError as err:  # a write into an open file names no file: name the one meant
        Path(tmp).unlink(missing_ok=True)
        if err.filename is None:
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    _atomic(Path(path), lambda handle: handle.write(text.encode()))


def write_json(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    write_text(path, json.dumps(payload, indent=2, allow_nan=True) + "\n")


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> None:
    _atomic(Path(path), lambda handle: save_npz(handle, arrays))


def save_npz(handle: BinaryIO, arrays: dict[str, np.ndarray]) -> None:
    """The arrays into ``handle``, compressed, none of them pickled (numpy before 2.1 has no
    ``allow_pickle`` in ``savez_compressed``: it would store the keyword as one more array)."""
    pickled = [name for name, a in arrays.items() if np.asarray(a).dtype.hasobject]
    if pickled:
        raise ValueError(f"save_npz: {', '.join(pickled)} would be pickled (object arrays)")
    np.savez_compressed(handle, **arrays)  # type: ignore[arg-type]  # (names, not options)


MAX_SUMMARY_BYTES = 1 << 24  # a summary.json larger than this is no summary (16 MiB)


def list_runs(base: str | os.PathLike) -> list[dict[str, str]]:
    """One row per run folder in ``base`` (those holding a summary.json), oldest first:
    name, status (``running`` only while its process lives, else ``unfinished``), the
    controller's method (a plug-in's ``package.module:Class``), simulated over requested
    duration, and the tracking error."""
    rows = []
    root = Path(base).expanduser()
    folders = sorted(root.glob("*/summary.json"), key=lambda p: p.stat().st_mtime)
    for path in folders:
        try:
            if path.stat().st_size > MAX_SUMMARY_BYTES:
                raise ValueError("too large for a summary")
            summary = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):  # RecursionError: nested too deeply
            summary = None
        if not isinstance(summary, dict):
            rows.append({"name": path.parent.name, "status": "unreadable"})
            continue
        rows.append(_run_row(path.parent.name, summary))
    for row in rows:
        row.setdefault("method", "-")
        row.setdefault("duration", "-")
        row.setdefault("tracking", "-")
    return rows


def _run_row(name: str, summary: dict[str, Any]) -> dict[str, str]:
    status = str(summary.get("status", "unknown"))
    if status == "running" and not _running_here(summary):
        status = "unfinished"
    row = {"name": name, "status": status, "method": str(summary.get("method", "-"))}
    simulated, duration = summary.get("simulated_s"), summary.get("duration_s")
    if isinstance(simulated, int | float) and isinstance(duration, int | float):
        row["duration"] = f"{simulated:g}/{duration:g} s"
    tracking = summary.get("tracking_error_max_m")
    if isinstance(tracking, int | float):
        row["tracking"] = f"{tracking:.3e} m"
    return row


def _running_here(summary: dict[str, Any]) -> bool:
    """Whether the process that wrote a ``running`` summary still lives (on another host:
    assumed so)."""
    pid = summary.get("pid")
    if summary.get("host") != socket.gethostname():
        return True
    return isinstance(pid, int) and _alive(pid)
