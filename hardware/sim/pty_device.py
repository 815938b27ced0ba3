"""A twin's serial cable: a raw pseudo-terminal behind a stable path that unplug/replug keep.

Both twins (firebird_twin, xbee_twin) sit on one; a driver opens `port`, as it would a
udev /dev/serial/by-id link, and finds its device gone while unplugged and back after.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import tty


class PtyDevice:
    """A raw pty whose slave is reached by the symlink `port` while plugged in.

    `plug()` opens a fresh pty and points `port` at it in one step (the path never names a
    half-made device); `unplug()` closes both ends and removes `port`. The twin reads and
    writes `master`; the slave is kept open so the master never sees EIO between opens.
    """

    def __init__(self, name: str, *, prefix: str, directory: str | None = None) -> None:
        """`port` is `directory/name`; without `directory`, a temporary one `close` removes."""
        self._own_dir = directory is None
        self._dir = directory if directory is not None else tempfile.mkdtemp(prefix=prefix)
        self.port = os.path.join(self._dir, name)
        """Path a driver opens; survives unplug/replug."""
        self.master: int | None = None
        self._slave: int | None = None
        self.device: str | None = None
        """The pty slave behind `port` while plugged in."""

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def plug(self) -> None:
        """A new pty behind `port` (after `unplug`, a different device on the same path)."""
        master, slave = os.openpty()
        # Raw both ends: a cooked pty would echo bytes itself (faking a robot's echo) and
        # mangle binary frames.
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        device = os.ttyname(slave)
        tmp = self.port + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(device, tmp)
        self.master, self._slave, self.device = master, slave, device
        os.replace(tmp, self.port)

    def unplug(self) -> None:
        """Pull the cable: close the pty and remove `port`, as a vanished USB adapter does."""
        for fd in (self.master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self._slave = None
        self.device = None
        with contextlib.suppress(OSError):
            os.unlink(self.port)

    def close(self) -> None:
        """Unplug for good and remove the temporary directory, if this made it."""
        self.unplug()
        if self._own_dir:
            with contextlib.suppress(OSError):
                os.rmdir(self._dir)
