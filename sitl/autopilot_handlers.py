"""Incoming side of the mock autopilot's MAVLink: one handler per message type ArduRover answers.

:class:`MessageHandlers` is a mixin of :class:`sitl.autopilot_vehicle.Vehicle`.
:meth:`~MessageHandlers.handle` dispatches a decoded message to ``_on_<type>`` and returns the
replies as ``(link, message)`` pairs; it never raises on bad input (malformed messages and
field values are counted in ``Vehicle.stats``). The handlers cover the GCS heartbeat, the
commands (arming, modes, message intervals, requested messages, home), ``SET_MODE``,
``REQUEST_DATA_STREAM``, ``RC_CHANNELS_OVERRIDE``, the parameter protocol, an always-empty
mission and ``TIMESYNC``.
"""

from __future__ import annotations

from sitl.autopilot_params import M
from sitl.autopilot_telemetry import AVAILABLE_MODES_ID, MESSAGE_NAMES, SEV_INFO, SEV_WARNING, STREAMS, Out

FORCE_ARM_MAGIC = (2989.0, 21196.0)
"""COMMAND_LONG 400 param2 values that skip the arming checks (GCS.h)."""


def _field_str(value) -> str:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    return str(value).split("\x00", 1)[0]


class MessageHandlers:
    """Message handling of :class:`~sitl.autopilot_vehicle.Vehicle` (a mixin: it changes the vehicle's state)."""

    # -------------------------------------------------------------- incoming messages
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def handle(self, msg, link: int = 0, src_system: int | None = None, src_component: int | None = None) -> list[Out]:
        """One decoded message from ``link`` → the replies. Never raises on bad input."""
        self.link(link)
        self.stats["received"] += 1
        try:
            mtype = msg.get_type()
        except Exception:
            self.stats["bad_data"] += 1
            return []
        if mtype == "BAD_DATA":
            self.stats["bad_data"] += 1
            return []
        if src_system is None:
            src_system = msg.get_srcSystem()
        if src_component is None:
            src_component = msg.get_srcComponent()
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is None:
            self.stats["unhandled"] += 1
            return []
        try:
            return handler(msg, link, src_system, src_component)
        except Exception:  # malformed field values: never fatal
            self.stats["bad_data"] += 1
            return []

    def _on_heartbeat(self, msg, link, src, comp):
        if src == self.gcs_sysid:
            self.gcs_last_seen_us = self.time_us
        if self.first_gcs_heartbeat is None and (src == self.gcs_sysid or msg.type == M.MAV_TYPE_GCS):
            self.first_gcs_heartbeat = (src, comp, link)
        return []

    def _ack(self, link, command, result, src, comp) -> Out:
        return (link, M.MAVLink_command_ack_message(command, result, 0, 0, src, comp))

    def _on_command_long(self, msg, link, src, comp):
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        return self._command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                           msg.param6, msg.param7), link, src, comp)

    def _on_command_int(self, msg, link, src, comp):
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        return self._command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z),
                             link, src, comp)

    def _command(self, command, p, link, src, comp) -> list[Out]:
        out: list[Out] = []
        result = M.MAV_RESULT_UNSUPPORTED
        after: list[Out] = []
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                result, out = self._arm(force=p[1] in FORCE_ARM_MAGIC)
            elif p[0] == 0.0:
                result, out = self._disarm()
        elif command == M.MAV_CMD_DO_SET_MODE:
            base = int(p[0])
            if base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ok, out = self.set_mode(int(p[1]))
                result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED
            else:
                result = M.MAV_RESULT_DENIED
        elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, out = self._set_message_interval(link, int(p[0]), p[1], p[2])
        elif command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            result, after = self._get_message_interval(link, int(p[0]))
        elif command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0])
            if msg_id == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
                result, after = self._get_message_interval(link, int(p[1]))
            elif msg_id == AVAILABLE_MODES_ID:   # param2: the mode's index from 1, 0 = every mode
                replies = self.available_modes(int(p[1]))
                result = M.MAV_RESULT_ACCEPTED if replies else M.MAV_RESULT_FAILED
                after = [(link, m) for m in replies]
            elif msg_id in MESSAGE_NAMES:
                result = M.MAV_RESULT_ACCEPTED
                reply = self.message(MESSAGE_NAMES[msg_id])
                after = [(link, reply)] if reply is not None else []
            else:
                result = M.MAV_RESULT_FAILED
        elif command == M.MAV_CMD_GET_HOME_POSITION:
            if self.home is None:
                result = M.MAV_RESULT_FAILED
            else:
                result, after = M.MAV_RESULT_ACCEPTED, [(link, self.message("HOME_POSITION"))]
        elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = M.MAV_RESULT_ACCEPTED, [(link, self.message("AUTOPILOT_VERSION"))]
        # ArduPilot answers at once and queues its STATUSTEXTs and requested messages behind the ACK
        return [self._ack(link, command, result, src, comp)] + out + after

    def _set_message_interval(self, link, msg_id, interval_us, p3) -> tuple[int, list[Out]]:
        """GCS_MAVLINK::set_message_interval: 0 = default rate, −1 = stop, other negatives denied."""
        if p3 != 0:
            return M.MAV_RESULT_DENIED, []
        name = MESSAGE_NAMES.get(msg_id)
        if name is None:
            return M.MAV_RESULT_DENIED, [self.statustext(SEV_INFO, f"No ap_message for mavlink id ({msg_id})", link)]
        interval_us = int(interval_us)
        if interval_us == 0:
            interval_ms = self._default_interval_ms(name)
        elif interval_us == -1:
            interval_ms = 0
        elif interval_us < 0:
            return M.MAV_RESULT_DENIED, []
        else:
            interval_ms = max(1, min(interval_us // 1000, 60000))
        self._set_interval(link, name, interval_ms)
        return M.MAV_RESULT_ACCEPTED, []

    def _get_message_interval(self, link, msg_id) -> tuple[int, list[Out]]:
        name = MESSAGE_NAMES.get(msg_id)
        if name is None:
            return M.MAV_RESULT_FAILED, [(link, M.MAVLink_message_interval_message(msg_id, 0))]
        interval_ms = self.link(link).intervals_ms.get(name, 0)
        return M.MAV_RESULT_ACCEPTED, [(link, M.MAVLink_message_interval_message(
            msg_id, interval_ms * 1000 if interval_ms > 0 else -1))]

    def _on_set_mode(self, msg, link, src, comp):
        if msg.target_system not in (0, self.sysid):
            self.stats["not_for_us"] += 1
            return []
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self.set_mode(msg.custom_mode)[1]   # ArduPilot sends no COMMAND_ACK for SET_MODE
        return []

    def _on_request_data_stream(self, msg, link, src, comp):
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        if msg.start_stop == 0:
            rate = 0
        elif msg.start_stop == 1:
            rate = msg.req_message_rate
        else:
            return []
        interval_ms = int(round(1000.0 / rate)) if rate > 0 else 0
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(STREAMS.values())
        elif msg.req_stream_id in STREAMS:
            groups = [STREAMS[msg.req_stream_id]]
        else:
            return []
        for names in groups:
            for name in names:
                self._set_interval(link, name, interval_ms)
        return []

    def _on_rc_channels_override(self, msg, link, src, comp):
        if src != self.gcs_sysid:
            self.stats["rejected_override"] += 1
            return []    # GCS_MAVLINK::handle_rc_channels_override: only from our GCS
        if not self._for_us(msg):
            self.stats["not_for_us"] += 1
            return []
        values = [getattr(msg, f"chan{i}_raw", 0) for i in range(1, 19)]
        for i, v in enumerate(values):
            if i < 8:
                if v != 65535:                       # UINT16_MAX: leave alone; 0: release
                    self.rc_override[i] = int(v)
                    self.rc_override_time_us[i] = self.time_us
            elif v not in (0, 65535):               # ch9-18: 0 and UINT16_MAX ignore, UINT16_MAX-1 releases
                self.rc_override[i] = 0 if v == 65534 else int(v)
                self.rc_override_time_us[i] = self.time_us
        self.gcs_last_seen_us = self.time_us
        return []

    def _on_param_request_list(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, self.params.value_message(name)) for name in self.params.names]

    def _on_param_request_read(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        name = _field_str(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                return []
            name = self.params.names[msg.param_index]
        if name not in self.params.names:
            return []
        return [(link, self.params.value_message(name))]

    def _on_param_set(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        name = _field_str(msg.param_id)
        if name not in self.params.names:
            return []
        if not self.params.writable(name) or self.params.canonical(name) in self.refused_params:
            # GCS_Param.cpp: a read-only parameter is denied, and its old value sent back
            return [self.statustext(SEV_WARNING, f"Param write denied ({name})", link),
                    (link, self.params.value_message(name))]
        self.params.set(name, msg.param_value)
        return [(None, self.params.value_message(name))]   # ArduPilot announces the new value on every link

    def _on_mission_request_list(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, M.MAVLink_mission_count_message(src, comp, 0, getattr(msg, "mission_type", 0)))]

    def _on_mission_clear_all(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, M.MAVLink_mission_ack_message(src, comp, M.MAV_MISSION_ACCEPTED,
                                                     getattr(msg, "mission_type", 0)))]

    def _on_mission_count(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_NO_SPACE
        return [(link, M.MAVLink_mission_ack_message(src, comp, result, getattr(msg, "mission_type", 0)))]

    def _on_mission_request_int(self, msg, link, src, comp):
        if not self._for_us(msg):
            return []
        return [(link, M.MAVLink_mission_ack_message(src, comp, M.MAV_MISSION_INVALID_SEQUENCE,
                                                     getattr(msg, "mission_type", 0)))]

    _on_mission_request = _on_mission_request_int

    def _on_timesync(self, msg, link, src, comp):
        if msg.tc1 != 0:
            return []
        return [(link, M.MAVLink_timesync_message(self.time_us * 1000, msg.ts1))]
