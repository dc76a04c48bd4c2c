"""The ``mati_monitor`` process: start the node, spin it, stop it cleanly; exit codes.

Run it as ``mati_monitor --ros-args -p config:=loops.yaml`` (console script),
``python -m mati_monitor.ros.node``, ``ros2 run mati_monitor mati_monitor --ros-args
--params-file config/params.yaml`` or with ``launch/mati_monitor.launch.py`` on a full ROS
install. Exit codes: 0 after SIGINT/SIGTERM/SIGHUP, 2 for a bad configuration (one line, no
traceback). The node itself is :class:`mati_monitor.ros.MatiMonitorNode`.

This module imports nothing heavy at its top: rclpy, numpy and the certifier are imported by
:func:`main` once its signal handlers are in place, since on a loaded machine importing them
takes a second or more, and a Ctrl-C then must end the start-up as cleanly as later.
"""

import sys

from mati_monitor.errors import EXIT_OK, EXIT_USAGE, MatiError
from mati_monitor.ros._args import check_arguments, one_line
from mati_monitor.ros._shutdown import ignore_further_signals, install_handlers, set_starting

__all__ = ['main']


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP (exit 0); a bad configuration exits 2.

    SIGINT/SIGTERM shut the rclpy context down from rclpy's signal handler, at any point of
    the start-up (certification) or of a callback; the rcl call that runs next then fails
    (``RCLError``: context is not valid, failed to create timer, failed to publish). Any
    exception raised once the context is no longer ok is therefore a clean shutdown. SIGHUP
    does the same from a Python handler (within a status period while idle). SIGINT and
    SIGHUP raise KeyboardInterrupt only during the start-up (the imports and the
    certification), to cut it short; a running callback always ends normally, and then the
    spin ends.
    """
    argv = sys.argv if args is None else list(args)
    try:
        # What rcl would refuse with a traceback (an empty -p value, a missing params file).
        check_arguments(argv)
    except MatiError as exc:
        return _usage_error(exc)
    set_starting(True)
    try:
        install_handlers()
        import rclpy
        from rclpy.exceptions import NameValidationException, ParameterException
        from rclpy.executors import ExternalShutdownException
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        from mati_monitor.ros._monitor_node import MatiMonitorNode
    except KeyboardInterrupt:
        ignore_further_signals()
        return EXIT_OK
    finally:
        # As before rclpy.init: the start-up below sets it again around the node's set-up.
        set_starting(False)
    try:
        rclpy.init(args=args)
    except (_rclpy.RCLError, _rclpy.UnknownROSArgsError, ValueError) as exc:
        # A bad name or rule in --ros-args, a broken params file: one line, exit 2.
        ignore_further_signals()
        return _usage_error(exc)
    node = None
    code = EXIT_OK
    try:
        set_starting(True)
        try:
            node = MatiMonitorNode(argv=argv)
        finally:
            set_starting(False)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        ignore_further_signals()
    except Exception as exc:
        if not rclpy.ok():
            ignore_further_signals()  # interrupted by SIGINT/SIGTERM: see above
        elif isinstance(exc, (MatiError, ParameterException, NameValidationException,
                              _rclpy.RCLError)):
            code = _usage_error(exc)
        else:
            raise
    finally:
        ignore_further_signals()
        if node is not None:
            _close_node(node, rclpy)
        rclpy.try_shutdown()
        ignore_further_signals()  # try_shutdown restored the handlers of before init
    return code


def _usage_error(exc: BaseException) -> int:
    print(f'mati_monitor: error: {one_line(exc)}', file=sys.stderr, flush=True)
    return EXIT_USAGE


def _close_node(node, rclpy) -> None:
    node.close()
    try:
        node.destroy_node()
    except Exception:
        if rclpy.ok():
            raise


if __name__ == '__main__':
    sys.exit(main())
