"""Keep the known, harmless lines native code prints out of the user's terminal, and nothing else.

Headless Blender prints `EGL Error (0x3009): EGL_BAD_MATCH: ...` three times while it makes its
OpenGL context for the first Eevee render of a process (it tries configurations until one fits the
display-less EGL device). They are not errors of the scan, but a terminal that starts with three
"Error" lines on every successful run teaches users to ignore error lines. C code writes them to
file descriptor 2 directly, past Python's sys.stderr, so they can only be caught there.

`Window` redirects file descriptor 2 into a file for a stretch of native work; when the stretch
ends, every line it caught that is not one of the known ones (`KNOWN_NOISE`) is written to the real
stderr, in order, so a real error is delayed to the end of the stretch but never hidden, and
everything caught is appended to the debug log (`log_path()`). A process that dies inside the
stretch leaves what it printed in `LOG.PID.tmp` beside the log.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
import time
from pathlib import Path

#: Lines (bytes, without the newline) that are known to be harmless: they go to the log only.
KNOWN_NOISE = (re.compile(rb"^EGL Error \(0x3009\): EGL_BAD_MATCH\b.*$"),)
#: Environment variable naming the debug log (default: LOG_NAME in the user's cache folder).
LOG_ENV = "TURNTABLE_SCANNER_LOG"
LOG_NAME = "native-stderr.log"
#: The log is started again when it has grown past this many bytes.
LOG_MAX_BYTES = 1 << 20


def log_path() -> Path:
    """The debug log: $TURNTABLE_SCANNER_LOG, else ~/.cache/turntable-scanner/native-stderr.log (or
    $XDG_CACHE_HOME's), else the temporary folder's when the cache folder cannot be made."""
    if os.environ.get(LOG_ENV):
        return Path(os.environ[LOG_ENV])
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "turntable-scanner"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        if os.access(cache, os.W_OK):
            return cache / LOG_NAME
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"turntable-scanner-{os.getuid() if hasattr(os, 'getuid') else 0}-{LOG_NAME}"


def is_known_noise(line: bytes) -> bool:
    line = line.rstrip(b"\r\n")
    return any(p.match(line) for p in KNOWN_NOISE)


class Window:
    """File descriptor 2 redirected into the debug log between open() and close() (or as a context
    manager); close() passes every caught line but the known ones on to the real stderr. Opening an
    open window, or closing a closed one, does nothing."""

    def __init__(self, what: str = "", path: Path | None = None, fd: int = 2):
        self.what, self.fd = what, fd
        self.path = Path(path) if path is not None else None
        self._saved = None
        self._log = None
        self._tmp = None

    @property
    def is_open(self) -> bool:
        return self._saved is not None

    def open(self) -> bool:
        """Start catching; False (and nothing changed) where fd 2 or the log cannot be used. What is
        caught goes to a file of this process's own beside the log (`LOG.PID.tmp`: processes that
        run at once, `--jobs`, each keep their own lines), appended to the log when the window closes."""
        if self.is_open:
            return True
        path = self.path or log_path()
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            catch = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError:
            return False
        _flush()
        try:
            self._saved = os.dup(self.fd)
        except OSError:
            os.close(catch)
            return False
        os.dup2(catch, self.fd)
        self._log, self.path, self._tmp = catch, path, tmp
        return True

    def close(self) -> list[bytes]:
        """Stop catching: fd 2 back, the caught lines that are not known noise written to it (and
        returned), everything caught appended to the log."""
        if not self.is_open:
            return []
        _flush()
        os.dup2(self._saved, self.fd)
        os.close(self._saved)
        self._saved = None
        try:
            os.lseek(self._log, 0, os.SEEK_SET)
            chunks = []
            while True:
                b = os.read(self._log, 1 << 16)
                if not b:
                    break
                chunks.append(b)
            caught = b"".join(chunks)
        finally:
            os.close(self._log)
            self._log = None
        passed = [line for line in caught.splitlines(keepends=True) if not is_known_noise(line)]
        if passed:
            data = b"".join(passed)
            os.write(self.fd, data if data.endswith(b"\n") else data + b"\n")
        self._append_to_log(caught)
        return passed

    def _append_to_log(self, caught: bytes) -> None:
        header = f"--- {time.strftime('%Y-%m-%dT%H:%M:%S')} pid {os.getpid()}: {self.what}\n".encode()
        try:
            if self.path.exists() and self.path.stat().st_size > LOG_MAX_BYTES:
                self.path.unlink()
            with open(self.path, "ab") as fh:  # one write: lines of processes closing at once do not interleave
                fh.write(header + caught + (b"" if caught.endswith(b"\n") or not caught else b"\n"))
            os.unlink(self._tmp)
        except OSError:
            pass  # the caught lines stay in LOG.PID.tmp

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
