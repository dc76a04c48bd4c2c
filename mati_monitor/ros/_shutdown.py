"""Signal handling of the node's process: what Ctrl-C, SIGTERM and SIGHUP do when.

Kept apart from :mod:`mati_monitor.ros.node` (the entry point, which may run as ``__main__``)
so that the node class and the entry point share one copy of it.
"""

import signal
import sys

__all__ = ['ignore_further_signals', 'install_handlers', 'set_starting']

#: Whether SIGINT may raise KeyboardInterrupt: only while the node starts.
_starting = False


def set_starting(starting: bool) -> None:
    """Let SIGINT and SIGHUP cut the start-up short (True) or only end the spin (False)."""
    global _starting
    _starting = starting


def ignore_further_signals() -> None:
    """Ignore SIGINT, SIGTERM and SIGHUP from now on (SIGKILL still works)."""
    # Once shutdown has begun, a repeated Ctrl-C (or SIGTERM after SIGINT) must not abort
    # close() half way: the evidence files would be left unfinished.
    # SIG_IGN, not a no-op handler: Python resets handlers (not ignored signals) to SIG_DFL
    # while it finalizes, and a signal then would kill the process.
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(signum, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread: nothing to protect
            pass


def _on_interrupt(signum, frame) -> None:
    # rclpy's own handler shuts the context down and then calls this one. Certification
    # may take seconds and runs no rcl call, so it is cut short here. Once the node spins,
    # the shutdown ends the spin after the running callback: a KeyboardInterrupt inside a
    # callback could cut short the finishing of an evidence file (left complete as .part).
    if _starting:
        raise KeyboardInterrupt


def _on_hangup(signum, frame) -> None:
    # The terminal went away (ssh dropped, tmux pane closed): stop as on SIGTERM, so that
    # the evidence files are finished instead of left as .part by the default action.
    rclpy = sys.modules.get('rclpy')  # not imported yet: the start-up is cut short below
    if rclpy is not None:
        rclpy.try_shutdown()
    if _starting:
        raise KeyboardInterrupt


def install_handlers() -> None:
    """Install the SIGINT and SIGHUP handlers; before ``rclpy.init``, which chains its own
    handler to the one installed before it. Not from the main thread: left alone."""
    try:
        signal.signal(signal.SIGINT, _on_interrupt)
        signal.signal(signal.SIGHUP, _on_hangup)
    except ValueError:  # not the main thread (embedded)
        pass
