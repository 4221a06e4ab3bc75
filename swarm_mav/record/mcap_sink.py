"""The writing side of a flight record: items from `FlightRecorder` into MCAP messages.

`McapSink` owns the file and the MCAP writer (foxglove-sdk's, ``mcap_writer``). It runs in the
recorder's writer thread, or in its forked child process; either way only it touches the file.
Every message is JSON (`_dumps`), on the topics and schemas of ``schema``, except the live view's
two foxglove-sdk protobuf channels and the column-form /swarm/<kind> messages of large swarms
(protobuf too, ``columns``).
Producers hand it vehicle keys (network * 256 + sysid); it writes them as the fields network and
sysid, and the network into the topic of a per-vehicle message (``schema.vehicle_topic``).

The live view hangs off `_write`, the one place every message passes: a painter
(swarm_mav.live.painter) is fed the telemetry, events and ticks and its messages (scene, status,
vehicles table, log) are written like any other; a live server (swarm_mav.live.server) is
handed every message written, with its schema, so a viewer sees the record's own bytes.
"""

from __future__ import annotations

import base64
import platform
from collections import Counter
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from swarm_mav import __version__
from swarm_mav.errors import RecordError
from swarm_mav.record import columns, schema
from swarm_mav.record.items import unpack_pumps, unpack_telemetry, unpack_tick
from swarm_mav.record.mcap_writer import RustMcapWriter
from swarm_mav.vehicle_key import NETWORK_STRIDE, split_keys

__all__ = ["McapSink", "FLUSH", "P_FLUSH", "poses_json", "COMPRESSION", "software_versions"]

PROFILE = ""  # plain JSON channels: no ROS profile
COMPRESSION = ("zstd", "lz4", "none")
_MCAP_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
FLUSH = object()  # thread mode: "close the current chunk" on the queue
P_FLUSH = "__flush__"  # process mode: the same, pickled (a tag rather than a sentinel object)
_FLEETS_KEPT = 256  # (kind, vehicles) row layouts kept by McapSink._fleet_rows


def software_versions() -> dict[str, str]:
    """Versions stored in /mission: swarm-mav, pymavlink, numpy, mcap, python."""
    out = {"swarm_mav": __version__, "numpy": np.__version__, "python": platform.python_version()}
    for dist in ("pymavlink", "mcap", "pyulog", "filterpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "absent"
    return out


def _dumps(obj: Any) -> bytes:
    """JSON bytes. orjson writes float64 as the shortest text that reads back to the same bits
    (so replay can compare setpoints exactly), serialises numpy arrays natively, and writes NaN
    and Inf as null (JSON has no NaN)."""
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


class McapSink:
    """An open flight record being written: the /mission message first, then items, then `finish`."""

    def __init__(self, path: Path, mission: dict[str, Any], *, compression: str, chunk_size: int,
                 flush_interval_s: float, per_vehicle_max: int, poses_rate_hz: float,
                 painter: Any = None, live: Any = None) -> None:
        try:
            self.file = open(path, "wb")  # noqa: SIM115 - open until finish()
        except OSError as exc:
            raise RecordError(f"cannot write the record {path}: {exc.strerror}") from exc
        if live is None:
            self.writer: Any = RustMcapWriter(self.file, chunk_size=chunk_size, compression=compression,
                                              profile=PROFILE)
        else:  # beside foxglove-sdk's server: mcap's Python writer (mcap_writer's docstring says why)
            self.writer = Writer(self.file, chunk_size=chunk_size, compression=_MCAP_COMPRESSION[compression],
                                 index_types=IndexType.ALL, enable_data_crcs=True)
            self.writer.start(profile=PROFILE, library=f"swarm-mav/{__version__}")
        # name -> (schema id, schema encoding, schema bytes, message encoding)
        self._schemas: dict[str, tuple[int, str, bytes, str]] = {}
        for name in schema.SCHEMAS:
            # protobuf (record.columns), registered on first use: small fleets never write it
            if name in columns.COLUMN_SCHEMA_NAMES:
                continue
            data = schema.schema_bytes(name)
            self._schemas[name] = (self.writer.register_schema(name, SchemaEncoding.JSONSchema, data),
                                   SchemaEncoding.JSONSchema, data, MessageEncoding.JSON)
        if painter is not None:  # its protobuf channels
            for name in schema.PROTOBUF_SCHEMAS:
                data = schema.protobuf_schema(name)
                self._schemas[name] = (self.writer.register_schema(name, SchemaEncoding.Protobuf, data),
                                       SchemaEncoding.Protobuf, data, MessageEncoding.Protobuf)
        self._painter = painter
        self._live = live
        if live is not None:  # advertised from the start, so a viewer can subscribe before the first tick
            kinds = ["mission", "event", "poses"] + (["scene", "status", "vehicles", "log"] if painter else [])
            for kind in kinds:
                name = schema.SCHEMA_NAME_BY_KIND[kind]
                _, schema_encoding, schema_data, encoding = self._schemas[name]
                live.channel(schema.LIVE_TOPIC_BY_KIND[kind], name, schema_encoding, schema_data, encoding)
        self._channels: dict[str, int] = {}
        self._fleets: dict[tuple[str, bytes], list[Any]] = {}  # _fleet_rows
        self.flush_interval_s = float(flush_interval_s)
        self.written: Counter[str] = Counter()
        self._telemetry_seq = 0
        self.last_t_ns = int(mission["t_ns"])
        self.log_start: int | None = None
        self.log_end: int | None = None
        self.error: BaseException | None = None
        self._per_vehicle_max = int(per_vehicle_max)
        self._pose_period_ns = int(1e9 / poses_rate_hz) if poses_rate_hz > 0 else 0
        self._next_pose_ns: int | None = None
        self._write(schema.MISSION_TOPIC, "mission", self.last_t_ns, _dumps(mission))
        self.writer.flush()  # the mission survives even if we are killed before the first chunk

    def fileno(self) -> int:
        return self.file.fileno()

    def _schema(self, name: str) -> tuple[int, str, bytes, str]:
        got = self._schemas.get(name)
        if got is None and name in columns.COLUMN_SCHEMA_NAMES:  # a large swarm's first column message
            data = columns.file_descriptor_set()
            got = self._schemas[name] = (self.writer.register_schema(name, SchemaEncoding.Protobuf, data),
                                         SchemaEncoding.Protobuf, data, MessageEncoding.Protobuf)
        if got is None:
            raise RecordError(f"no schema {name!r} in this record")
        return got

    def _channel(self, topic: str, kind: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            schema_id, _, _, encoding = self._schema(schema.SCHEMA_NAME_BY_KIND[kind])
            cid = self.writer.register_channel(topic, encoding, schema_id)
            self._channels[topic] = cid
        return cid

    def _write(self, topic: str, kind: str, t_ns: int, data: bytes) -> None:
        cid = self._channel(topic, kind)
        self.writer.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns)
        if self._live is not None:  # the same bytes, live: what is seen is what is recorded
            name = schema.SCHEMA_NAME_BY_KIND[kind]
            _, schema_encoding, schema_data, encoding = self._schema(name)
            self._live.publish(topic, name, schema_encoding, schema_data, encoding, data, t_ns)
        self.written[kind] += 1
        self._span(t_ns, t_ns)

    def _rows(self, kind: str, t_ns: int, tick: int | None, sysids: np.ndarray,
              cols: dict[str, Any], sample_t_ns: np.ndarray | None = None) -> None:
        """Write N rows of one kind: per-vehicle JSON messages, or one column-form /swarm message
        (protobuf, record.columns). cols : field -> (N, ...) array, or None (null for every vehicle)."""
        n = sysids.size
        if n > self._per_vehicle_max:
            if sample_t_ns is not None:
                cols = {"sample_t_ns": sample_t_ns, **cols}
            self._write(schema.swarm_topic(kind), f"swarm_{kind}", t_ns, columns.encode(kind, t_ns, tick, sysids, cols))
            return
        fleet = self._fleet_rows(kind, sysids)
        net_l, sid_l = fleet[0], fleet[1]
        t_l = sample_t_ns.tolist() if sample_t_ns is not None else [t_ns] * n
        lists = [v.tolist() if isinstance(v, np.ndarray) else [None] * n if v is None else v for v in cols.values()]
        names = list(cols)
        datas = []
        for i in range(n):
            row: dict[str, Any] = {"t_ns": t_l[i], "network": net_l[i], "sysid": sid_l[i], "tick": tick}
            for k, v in zip(names, lists):
                row[k] = v[i]
            datas.append(_dumps(row))
        self._write_rows(fleet, kind, t_l, datas)

    def _fleet_rows(self, kind: str, sysids: np.ndarray) -> list[Any]:
        """[networks, sysids, topics, channel ids or None] of these vehicles' `kind` rows: most often
        the same fleet tick after tick, so kept by the keys' bytes (a bounded number of them)."""
        key = (kind, sysids.tobytes())
        got = self._fleets.get(key)
        if got is None:
            if len(self._fleets) >= _FLEETS_KEPT:  # (arrival orders of a real-time telemetry batch vary)
                self._fleets.clear()
            net_a, sid_a = split_keys(sysids)
            got = self._fleets[key] = [net_a.tolist(), sid_a.tolist(),
                                       [schema.vehicle_topic(k, kind) for k in sysids.tolist()], None]
        return got

    def _write_rows(self, fleet: list[Any], kind: str, t_l: list[int], datas: list[bytes]) -> None:
        """`_write` of a fleet's messages of one kind (at t_l[i], bytes datas[i]), the bookkeeping once."""
        cids = fleet[3]
        if cids is None or self._live is not None or not t_l:  # first time: channels registered as written
            for topic, t, data in zip(fleet[2], t_l, datas):
                self._write(topic, kind, t, data)
            if self._live is None:
                fleet[3] = [self._channels[topic] for topic in fleet[2]]
            return
        self.writer.add_messages(cids, t_l, datas)
        self.written[kind] += len(t_l)
        self._span(min(t_l), max(t_l))

    def _span(self, lo: int, hi: int) -> None:
        """Widen the log's time span (and the latest time written) to messages at lo..hi ns."""
        if self.log_start is None or lo < self.log_start:
            self.log_start = lo
        if self.log_end is None or hi > self.log_end:
            self.log_end = hi
        if hi > self.last_t_ns:
            self.last_t_ns = hi

    def handle(self, item: tuple[Any, ...]) -> None:
        """Write the messages of one producer item (a tick, a telemetry batch, a record, frames, an event)."""
        op = item[0]
        if op == "tick":
            self._write_tick(*unpack_tick(item))
        elif op == "telemetry_batch":
            t_a, sys_a, tb_a, pv, pm, rx, tick = unpack_telemetry(item)
            m = sys_a.size
            seq = np.arange(self._telemetry_seq, self._telemetry_seq + m, dtype=np.int64)
            self._telemetry_seq += m
            cols = {"time_boot_ms": tb_a, "position_vehicle": pv, "position_mission": pm, "receive_ns": rx, "seq": seq}
            t_msg = int(t_a.max()) if m else self.last_t_ns
            self._rows("telemetry", t_msg, tick, sys_a, cols, sample_t_ns=t_a)
            if self._painter is not None:
                self._painter.on_telemetry(t_a, sys_a)
        elif op == "pumps":  # FlightRecorder.pumps: each pump's items, as if put one by one
            for one in unpack_pumps(item):
                self.handle(one)
        elif op == "one":
            _, kind, sysid, t_ns, fields = item
            net, sid = divmod(sysid, NETWORK_STRIDE)
            msg: dict[str, Any] = {"t_ns": t_ns, "network": net, "sysid": sid}
            msg.update(fields)
            if kind == "telemetry":
                msg["seq"] = self._telemetry_seq
                self._telemetry_seq += 1
                if self._painter is not None:
                    self._painter.on_telemetry(t_ns, sysid)
            self._write(schema.vehicle_topic(sysid, kind), kind, t_ns, _dumps(msg))
        elif op == "raw":
            _, direction, t_ns, frames = item
            self._write_raw(direction, t_ns, frames)
        elif op == "raw_batch":  # FlightRecorder.raw_batch: sysids, times or None, lengths, the frames' bytes
            _, direction, t_ns, sys_a, times, lens, blob = item
            blob = memoryview(blob)  # bytes or a uint8 array (the child's shared ring): slices without copies
            ends = np.cumsum(lens).tolist()
            starts = [0, *ends[:-1]] if ends else []
            t_l = [t_ns] * len(ends) if times is None else times.tolist()
            self._write_raw(direction, t_ns, [(s, t, blob[a:b]) for s, t, a, b in
                                              zip(sys_a.tolist(), t_l, starts, ends, strict=True)])
        elif op == "event":
            _, kind, sysid, t_ns, text = item
            text = text if isinstance(text, str) else text.text()  # writer.EventText
            self._write_event(self.last_t_ns if t_ns is None else t_ns, kind, sysid, text)

    def _write_raw(self, direction: str, t_ns: int, frames: list[tuple[int, int, bytes | memoryview]]) -> None:
        """One /mavlink/raw message of (vehicle key, log time, bytes) frames."""
        self._write(schema.RAW_TOPIC, "raw", t_ns, _dumps({
            "t_ns": t_ns, "direction": direction,
            "frames": [{"network": s // NETWORK_STRIDE, "sysid": s % NETWORK_STRIDE, "t_ns": t,
                        "data": base64.b64encode(d).decode()} for s, t, d in frames]}))

    def _write_event(self, t_ns: int, kind: str, sysid: int | None, text: str) -> None:
        net, sid = (None, None) if sysid is None else divmod(sysid, NETWORK_STRIDE)
        self._write(schema.EVENTS_TOPIC, "event", t_ns,
                    _dumps({"t_ns": t_ns, "kind": kind, "network": net, "sysid": sid, "text": text}))
        if self._painter is not None:
            self._write_live(t_ns, self._painter.on_event(t_ns, kind, sysid, text))

    def _write_live(self, t_ns: int, messages: list[tuple[str, str, bytes]]) -> None:
        for topic, kind, data in messages:
            self._write(topic, kind, t_ns, data)

    def _write_tick(self, t_ns: int, tick: int, sys_a: np.ndarray, p_hat: Any, v_hat: Any, cov: Any,
                    phi: Any, theta: Any, theta_dot: Any, u: Any, vd_hat: Any, sp: Any, position: Any,
                    t_s: float | None = None, active_pairs: Any = None) -> None:
        if p_hat is not None:
            self._rows("estimate", t_ns, tick, sys_a, {"p_hat": p_hat, "v_hat": v_hat, "covariance": cov})
        if phi is not None:
            self._rows("controller", t_ns, tick, sys_a, {
                "phi": phi, "theta": theta, "theta_dot": theta_dot, "u": u, "vd_hat": vd_hat})
        if sp is not None:
            tb, tm, cf, pos, vel, acc, yaw, yr = sp
            self._rows("setpoint", t_ns, tick, sys_a, {
                "time_boot_ms": tb, "type_mask": tm, "coordinate_frame": cf, "position": pos,
                "velocity": vel, "acceleration": acc, "yaw": yaw, "yaw_rate": yr})
        pts = position if position is not None else p_hat
        if pts is not None and (self._next_pose_ns is None or t_ns >= self._next_pose_ns):
            self._write(schema.POSES_TOPIC, "poses", t_ns, poses_json(t_ns, pts))
            self._next_pose_ns = t_ns + self._pose_period_ns
        if self._painter is not None and t_s is not None and pts is not None:
            self._write_live(t_ns, self._painter.on_tick(t_ns, t_s, tick, sys_a, pts, v_hat, vd_hat, active_pairs))

    def defer_statuses(self) -> None:
        """From now on the painter's /swarm/status of the whole fleet are noted and written at once
        by `end_batch` (the writer process calls it after each batch of items it receives)."""
        if self._painter is not None:
            self._painter.defer_statuses = True

    def end_batch(self) -> None:
        """Write the statuses the painter noted since the last batch, each at its tick's log time."""
        if self._painter is not None:
            for t_ns, (topic, kind, data) in self._painter.take_statuses():
                self._write(topic, kind, t_ns, data)

    def finish(self, dropped: dict[str, int]) -> tuple[dict[str, int], int | None, int | None, str | None]:
        """Close the file: the drop count to /events, the summary and footer. Returns (written per kind,
        log start, log end, error text or None)."""
        total = sum(dropped.values())
        try:
            if self.error is None:
                self.end_batch()
                text = (f"recorder dropped {total} records (queue full): {dropped}" if total
                        else "recorder dropped 0 records")
                self._write_event(self.last_t_ns, "recorder", None, text)
            self.writer.finish()
        except BaseException as exc:
            self.error = self.error or exc
        finally:
            self.file.close()
        err = None if self.error is None else f"{type(self.error).__name__}: {self.error}"
        return dict(self.written), self.log_start, self.log_end, err


def poses_json(t_ns: int, positions_ned: Any) -> bytes:
    """foxglove.PosesInFrame JSON for N positions in the mission frame (NED), shown as ENU."""
    p = np.asarray(positions_ned, dtype=float)
    p = p.reshape(p.shape[0], -1) if p.ndim > 1 else p.reshape(1, -1)
    n, dim = p.shape
    enu = np.zeros((n, 3))
    enu[:, 0] = p[:, 1]  # east
    enu[:, 1] = p[:, 0]  # north
    if dim >= 3:
        enu[:, 2] = -p[:, 2]  # up
    enu = np.where(np.isfinite(enu), enu, 0.0)  # the schema's numbers may not be null
    ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return _dumps({
        "timestamp": {"sec": sec, "nsec": nsec},
        "frame_id": schema.POSES_FRAME_ID,
        "poses": [{"position": {"x": x, "y": y, "z": z}, "orientation": ident} for x, y, z in enu.tolist()],
    })
