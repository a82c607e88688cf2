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
    result = {"seconds": 0.0, "done": "done"}  # the caller may say what was done instead
    try:
        yield result
    finally:
        stop.set()
        if thread is not None:
            thread.join()
        result["seconds"] = time.perf_counter() - t0
        if enabled:
            end = "\r" if tty else ""
            sys.stderr.write(f"{end}{label} ... {result['done']} in {result['seconds']:.1f} s\n")
            sys.stderr.flush()


_CACHE_EVENTS = {"/jax/compilation_cache/cache_hits": "hits", "/jax/compilation_cache/cache_misses": "misses"}
_cache_counts = {"hits": 0, "misses": 0}
_listening = False


def _count_cache_event(event: str, **_):
    kind = _CACHE_EVENTS.get(event)
    if kind is not None:
        _cache_counts[kind] += 1


@contextmanager
def compiling(what: str, enabled: bool = True):
    """:func:`phase` around ``lower(...).compile()`` of ``what``: it ends by saying whether the
    program was compiled or loaded from JAX's persistent compilation cache (which cannot be
    known before), so a load of seconds is not reported as a compile."""
    global _listening
    import jax

    if not _listening:
        jax.monitoring.register_event_listener(_count_cache_event)
        _listening = True
    before = dict(_cache_counts)
    with phase(f"preparing {what}", enabled) as result:
        yield result
        # JAX writes a cache entry (a miss) for every program it compiles that is worth keeping
        loaded = _cache_counts["hits"] > before["hits"] and _cache_counts["misses"] == before["misses"]
        result["done"] = "loaded from the compilation cache" if loaded else "compiled"
