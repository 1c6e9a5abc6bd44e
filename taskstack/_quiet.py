"""Silencing what native code writes straight to the process's file descriptors."""

from __future__ import annotations


class quiet_native_output:
    """Context manager: discard what is written to the file descriptors ``fds`` (default 1, stdout) inside.

    PyBullet prints ``pybullet build time: ...`` to stderr from C when it is imported, and
    panda-gym's connection prints ``argv[0]=...`` lines to stdout; neither goes through
    ``sys.stdout``/``sys.stderr``, and the latter would land in the middle of a ``--json`` document.
    Everything written to those descriptors inside is discarded, Python's own output too (it is
    flushed before and after), so only an import or an environment's construction should run inside
    it; an exception raised inside is reported after the descriptors are restored.

    Args:
        fds: File descriptors to silence (1 stdout, 2 stderr).
    """

    def __init__(self, *fds: int):
        self.fds = fds or (1,)

    def _flush(self) -> None:
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        self._libc.fflush(None)  # C's buffered output goes where the descriptor points now

    def __enter__(self):
        import ctypes
        import os

        self._libc = ctypes.CDLL(None)
        self._flush()
        self._saved = [os.dup(fd) for fd in self.fds]
        devnull = os.open(os.devnull, os.O_WRONLY)
        for fd in self.fds:
            os.dup2(devnull, fd)
        os.close(devnull)
        return self

    def __exit__(self, *exc):
        import os

        self._flush()
        for fd, saved in zip(self.fds, self._saved):
            os.dup2(saved, fd)
            os.close(saved)
        return False
