"""Which signal stopped the command: every layer that turns a stop into a sentence or a record asks here.

The command line turns SIGTERM (systemd, Slurm, ``timeout``) into the ``KeyboardInterrupt`` that Ctrl-C raises, so that
every command stops its axes the same way; it notes the signal here first. This module imports nothing, so every
layer may read it.
"""

from __future__ import annotations

_stopped_by = {"signal": "SIGINT"}


def note_signal(name: str) -> None:
    """Record that ``name`` (``SIGINT`` or ``SIGTERM``) is what stops the command."""
    _stopped_by["signal"] = name


def stop_signal() -> str:
    """``SIGTERM`` if that signal stopped the command, else ``SIGINT`` (Ctrl-C)."""
    return _stopped_by["signal"]


def stop_words() -> str:
    """The stop as a person names it: ``SIGTERM`` or ``Ctrl-C``."""
    return "SIGTERM" if stop_signal() == "SIGTERM" else "Ctrl-C"
