"""The machine a process runs on, and how its sizes read: memory, human-readable bytes."""
from __future__ import annotations

import os
import socket

from artgen.errors import MemoryShort

#: the share of a machine's memory one variant's views may take while they render
MEMORY_SHARE = 0.5


def memory_bytes() -> int:
    """This machine's physical memory."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB", "EB"):
        if abs(n) < 1000 or unit == "EB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} EB"


def machine() -> str:
    """This machine as a person names it: host name, cores and memory."""
    return f"{socket.gethostname()}, {os.cpu_count()} cores, {human_bytes(memory_bytes())}"


def fits_memory(need: int) -> bool:
    """Whether `need` bytes (one variant's views while they render) fit in this
    machine's share for them."""
    return need <= memory_bytes() * MEMORY_SHARE


def check_memory(need: int, what: str) -> None:
    """A MemoryShort unless `need` bytes (what one variant's views take while they
    render, `what` saying whose) fit in this machine's share for them."""
    if not fits_memory(need):
        raise MemoryShort(f"{what} would need about {human_bytes(need)} of memory per "
                          f"variant; this machine ({machine()}) has room for "
                          f"{human_bytes(memory_bytes() * MEMORY_SHARE)}: render on "
                          "workers with more memory, or plan fewer or smaller views")
