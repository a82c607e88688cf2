"""A one-line progress indication on stderr for long blocking calls.

Compilation and a jitted rollout are single blocking calls, so the line shows
the phase and the seconds elapsed, refreshed by a background thread.  Silent
when stderr is not a terminal unless ``force`` is set (then one line per phase).
"""
from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager


@contextmanager
def phase(label: str, enabled: bool = True):
    t0 = time.perf_counter()
    tty = sys.stderr.isatty()
    stop = threading.Event()

    def tick():
        while not stop.wait(0.5):
            sys.stderr.write(f"\r{label} ... {time.perf_counter() - t0:5.1f} s")
            sys.stderr.flush()

    thread = None
    if enabled:
        if tty:
            thread = threading.Thread(target=tick, daemon=True)
            thread.start()
        else:
            sys.stderr.write(f"{label} ...\n")
            sys.stderr.flush()
    result = {"seconds": 0.0}
    try:
        yield result
    finally:
        stop.set()
        if thread is not None:
            thread.join()
        result["seconds"] = time.perf_counter() - t0
        if enabled:
            end = "\r" if tty else ""
            sys.stderr.write(f"{end}{label} ... done in {result['seconds']:.1f} s\n")
            sys.stderr.flush()
