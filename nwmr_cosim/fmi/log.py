"""FMI 2 log messages routed to the Python object that owns the FMU instance.

fmpy's FMI 2 logger proxy (which formats the printf-style varargs in C) keeps ONE logger per
process: whichever callback was registered last receives every FMI 2 instance's messages, and
a freed callback object crashes the process at the next message from any instance. So there
is exactly one Python logger here, created once and never freed; it routes each message by
the instance's componentEnvironment (a key into a table of weak references) to its owner's
``log_message(status, category, message)``. Every FMI 2 instance this package creates gets
its callbacks from ``callbacks(owner)``; none registers a logger of its own.

Examples
--------
>>> cb, key = callbacks(self)            # doctest: +SKIP
>>> fmu.instantiate(callbacks=cb)        # doctest: +SKIP
>>> release(key)                         # after fmi2FreeInstance
"""

from __future__ import annotations

import ctypes
import itertools
import weakref

from fmpy import fmi2

__all__ = ["callbacks", "release", "format_message"]

_SINKS = {}
_KEYS = itertools.count(1)
_LOGGER = []
_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


def _route(env, instance, status, category, message):
    ref = _SINKS.get(env or 0)
    owner = ref() if ref is not None else None
    if owner is not None:
        owner.log_message(status, category, message)


def _logger():
    if not _LOGGER:
        _LOGGER.append(fmi2.fmi2CallbackLoggerTYPE(_route))
    return _LOGGER[0]


def callbacks(owner):
    """(fmi2CallbackFunctions, key) for one instance whose messages go to ``owner``.

    The owner keeps the returned structure alive as long as the instance lives and calls
    ``release(key)`` after freeing it. Messages of an instance whose owner is gone are dropped.
    """
    cb = fmi2.fmi2CallbackFunctions()
    cb.logger = _logger()
    cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
    cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
    key = next(_KEYS)
    _SINKS[key] = weakref.ref(owner)
    cb.componentEnvironment = ctypes.c_void_p(key)
    try:
        from fmpy.logging import addLoggerProxy  # fmpy's C logger proxy is optional: absent on some builds
        addLoggerProxy(ctypes.byref(cb))     # the same never-freed logger every time
    except Exception:
        pass
    return cb, key


def release(key):
    """Forget an instance's owner (its later messages, if any, are dropped)."""
    _SINKS.pop(key, None)


def format_message(status, category, message):
    """One log line "[STATUS] category: message" from the raw callback arguments."""
    try:
        label = _LABELS[status]
    except (IndexError, TypeError):
        label = str(status)
    dec = (lambda b: b.decode("utf-8", "replace") if isinstance(b, bytes) else str(b or ""))
    return f"[{label}] {dec(category)}: {dec(message)}".replace("\n", " ")
