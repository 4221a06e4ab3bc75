"""Capture what a third-party reader prints, down to the file descriptors, so it can be counted.

pymavlink's dataflash reader reports each bad header on stderr, from Python and from its C
indexer alike (the C side writes to fd 2 directly, past ``sys.stderr``): a random 300 kB file
printed 14,708 lines. `captured_output` sends fds 1 and 2 (and ``sys.stdout`` / ``sys.stderr``)
to a temporary file for the duration of the block; ``.text`` holds it afterwards.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from collections.abc import Iterator

__all__ = ["Captured", "captured_output"]


class Captured:
    text: str = ""

    def count(self, *needles: str) -> int:
        """Lines of the captured text that contain any of ``needles``."""
        return sum(1 for line in self.text.splitlines() if any(n in line for n in needles))


@contextlib.contextmanager
def captured_output() -> Iterator[Captured]:
    result = Captured()
    py_text = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(AttributeError, ValueError, OSError):
                stream.flush()
        saved: list[tuple[int, int]] = []
        for fd in (1, 2):
            with contextlib.suppress(OSError):
                saved.append((fd, os.dup(fd)))
                os.dup2(tmp.fileno(), fd)
        try:
            with contextlib.redirect_stdout(py_text), contextlib.redirect_stderr(py_text):
                yield result
        finally:
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)
            tmp.seek(0)
            result.text = py_text.getvalue() + tmp.read().decode("utf-8", "replace")
