"""Helper threads that work beside a software renderer without holding it up."""

from __future__ import annotations

import os
import sys
import threading

#: The nice value of a helper thread: the lowest priority.
HELPER_NICE = 19


def lower_priority() -> None:
    """Run the calling thread at nice :data:`HELPER_NICE` (Linux; elsewhere nothing changes).

    For the ``initializer`` of the thread pools that encode, write, annotate and prepare the next
    flight beside the renderer. llvmpipe rasterises every frame on all cores and the frame waits
    for its slowest raster thread, so a helper of the same priority that takes a core costs the
    render more than its own work (on 2 cores, a 2-thread pool at normal priority made the
    renders about 20 % slower). At the lowest priority the helpers use the moments a core is idle
    — while the render thread builds a scene or post-processes a frame — and give the core back
    as soon as a raster thread wants it. Linux keeps a nice value per thread, so only the caller
    is lowered; other systems apply it to the whole process, so there it is left alone.
    """
    if sys.platform.startswith("linux"):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), HELPER_NICE)
