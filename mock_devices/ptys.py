"""Pseudo-terminal pairs: the emulator holds the raw master end, a driver opens the slave path like a port."""

from __future__ import annotations

import os
import tty
from dataclasses import dataclass


@dataclass
class Pty:
    """One pty pair. ``path`` is what a driver opens (``serial_for_url(path)``); ``master`` is the emulator's fd."""

    master: int
    slave: int
    path: str

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def open_pty() -> Pty:
    """A new pty pair with both ends raw, so no echo and no CR/LF translation corrupt the bytes."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return Pty(master=master, slave=slave, path=os.ttyname(slave))
