"""The node's own Foxglove WebSocket server: a live view without ``foxglove_bridge``.

With ROS 2 from PyPI there is no ``foxglove_bridge`` (a C++ package). When the parameter
``foxglove_port`` is set (0, the default, is off), the node starts a server of the
``foxglove-sdk`` package (the extra ``.[foxglove]``, imported only then) on
``foxglove_host:foxglove_port`` (default 127.0.0.1, this machine only) and logs to it what it
publishes, with the schemas (``ros2msg`` text of the installed ``.msg`` files) and the
encoding (``cdr``, the bytes of ``rclpy.serialization.serialize_message``) of the ROS topics:

- ``/mati_status`` (``diagnostic_msgs/msg/DiagnosticArray``) with every status;
- ``/mati_status/<loop>/interval`` (``std_msgs/msg/Float64MultiArray``) with every status;
- ``/mati_status/<loop>/events`` (``diagnostic_msgs/msg/DiagnosticStatus``), one message per
  violation and per warning (:func:`mati_monitor.annotations.event_report`; these are sent to
  Foxglove only, not published on ROS).

The Foxglove app connects to ``ws://127.0.0.1:PORT`` (Open connection, Foxglove WebSocket)
and the shipped layout ``config/mati_status.foxglove.json`` shows the loop as with the bridge.
Where ``foxglove_bridge`` is installed, leave the port at 0: nothing changes.
"""

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message

from mati_monitor.annotations import EVENTS_TYPE, INTERVAL_TYPE, STATUS_TYPE, event_report
from mati_monitor.errors import ConfigError

__all__ = ['FoxgloveLive', 'CDR']

#: Message encoding of the channels (the CDR bytes of the ROS messages).
CDR = 'cdr'


def _schema(foxglove, msg_type: str):
    from mati_monitor.bag import ROS2MSG, definition_text

    return foxglove.Schema(name=msg_type, encoding=ROS2MSG,
                           data=definition_text(msg_type).encode())


class FoxgloveLive:
    """A Foxglove WebSocket server with one channel per topic the node shows.

    Parameters
    ----------
    host : str
        Address to bind.
    port : int
        Port, 1..65535.
    status_topic : str
        The node's fully qualified status topic.
    loops : sequence of (str, str)
        Per loop, its interval topic and its events topic, in the node's loop order.

    Raises
    ------
    ConfigError
        If ``foxglove-sdk`` is not installed, or the server cannot listen there.
    """

    def __init__(self, host: str, port: int, status_topic: str, loops) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("parameter foxglove_port is set but foxglove-sdk is not "
                              "installed: pip install -e '.[foxglove]' (or foxglove-sdk)"
                              ) from None
        self._context = foxglove.Context()
        schemas = {name: _schema(foxglove, name)
                   for name in (STATUS_TYPE, INTERVAL_TYPE, EVENTS_TYPE)}

        def channel(topic: str, msg_type: str):
            return foxglove.Channel(topic, schema=schemas[msg_type], message_encoding=CDR,
                                    context=self._context)

        self._status = channel(status_topic, STATUS_TYPE)
        self._loops = [(channel(interval, INTERVAL_TYPE), channel(events, EVENTS_TYPE))
                       for interval, events in loops]
        try:
            self._server = foxglove.start_server(name='mati_monitor', host=host, port=port,
                                                 context=self._context)
        except Exception as exc:  # the SDK raises RuntimeError (address in use, bad host)
            text = ' '.join(str(exc).split()) or type(exc).__name__
            raise ConfigError(f'Foxglove server on {host}:{port} cannot start: {text}'
                              ) from None

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def status(self, array, log_time_ns: int) -> None:
        """Send one DiagnosticArray (the message the node publishes) on the status channel."""
        if self._status.has_sinks():
            self._status.log(serialize_message(array), log_time=log_time_ns)

    def interval(self, loop: int, msg, log_time_ns: int) -> None:
        """Send one Float64MultiArray of loop number ``loop``."""
        channel = self._loops[loop][0]
        if channel.has_sinks():
            channel.log(serialize_message(msg), log_time=log_time_ns)

    def event(self, loop: int, loop_name: str, event, log_time_ns: int) -> None:
        """Send a violation or warning of loop number ``loop`` (other events are not sent)."""
        channel = self._loops[loop][1]
        report = event_report(loop_name, event) if channel.has_sinks() else None
        if report is None:
            return
        msg = DiagnosticStatus(level=bytes([report.level]), name=report.name,
                               message=report.message, hardware_id=report.hardware_id,
                               values=[KeyValue(key=k, value=v) for k, v in report.values])
        channel.log(serialize_message(msg), log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server (twice is fine)."""
        server, self._server = getattr(self, '_server', None), None
        if server is not None:
            server.stop()
