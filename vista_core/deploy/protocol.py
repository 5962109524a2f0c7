"""Wire protocol: versioned msgpack messages, numpy arrays as raw bytes, validated on receipt.

Every message is a msgpack map ``{"schema": <name>, "v": <version>, ...fields}``. A numpy array is
a map ``{"nd": <dtype str>, "shape": [...], "data": <raw little-endian bytes>}`` whose dtype must
be one of :data:`DTYPES`. Nothing is ever unpickled: msgpack yields only maps, lists, numbers,
strings and bytes, and :func:`decode` checks every field's type, every array's dtype and shape,
and that floats are finite, raising :class:`ProtocolError` with the reason otherwise.

Key expressions (``<id>`` a robot, satellite or model name: ``[A-Za-z0-9_-]+``):

====================================  ==============================================  ===========
``vista/robots/<id>/obs``             :class:`Observation` (robot publishes)           put
``vista/robots/<id>/cmd``             :class:`Command` -> :class:`CommandReply`         query (host only)
``vista/satellites/<s>/chunks/<id>``  :class:`ActionChunk` (satellite s, for robot id)   put
``vista/satellites/<id>/config``      JSON :class:`SatelliteConfig` -> JSON ack        query (host only)
``vista/health/<kind>/<id>``          :class:`Health` (robots, satellites)             put
``vista/alive/<kind>/<id>``           liveliness token of each node                    liveliness
``vista/models/published``            :class:`ModelPublished`                          put
``vista/host/status``                 JSON status of the whole service                 query
====================================  ==============================================  ===========

Units: positions in metres, quaternions ``xyzw`` (unit), gripper widths in metres, times in
integer nanoseconds since the Unix epoch (``time.time_ns()``), step period ``dt_s`` in seconds.
Poses are in the robot's task frame (the frame its Cartesian interface takes).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any, ClassVar

import msgpack
import numpy as np

PROTOCOL_VERSION = 1
DTYPES = {"uint8", "float32", "float64", "int64"}
_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
MAX_NDIM = 8


class ProtocolError(ValueError):
    """A message that does not follow the protocol (the text says why)."""


def key_obs(robot: str) -> str:
    return f"vista/robots/{robot}/obs"


def key_cmd(robot: str) -> str:
    return f"vista/robots/{robot}/cmd"


def key_chunk(satellite: str, robot: str) -> str:
    """Where satellite ``satellite`` publishes ``robot``'s chunks: the router lets only that
    satellite's user put there, so the key itself says who sent a chunk."""
    return f"vista/satellites/{satellite}/chunks/{robot}"


KEY_CHUNKS = "vista/satellites/*/chunks/*"


def chunk_key_ids(key: str) -> tuple[str, str] | None:
    """(satellite, robot) of a chunk key, or None if it is not one."""
    parts = str(key).split("/")
    if len(parts) == 5 and parts[:2] == ["vista", "satellites"] and parts[3] == "chunks":
        return parts[2], parts[4]
    return None


def key_config(satellite: str) -> str:
    return f"vista/satellites/{satellite}/config"


def key_health(kind: str, node: str) -> str:
    return f"vista/health/{kind}/{node}"


def key_alive(kind: str, node: str) -> str:
    return f"vista/alive/{kind}/{node}"


KEY_MODELS = "vista/models/published"
KEY_STATUS = "vista/host/status"
KEY_ALIVE_SATELLITES = "vista/alive/satellites/*"


def check_id(value: str, what: str = "id") -> str:
    if not isinstance(value, str) or not _ID.match(value):
        raise ProtocolError(f"{what} {value!r} is not a valid identifier ([A-Za-z0-9_-], 1-64 characters)")
    return value


# --- arrays ------------------------------------------------------------------------------------
def _pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    if a.dtype.name not in DTYPES:
        raise ProtocolError(f"dtype {a.dtype} is not allowed on the wire ({', '.join(sorted(DTYPES))})")
    return {"nd": a.dtype.name, "shape": list(a.shape), "data": a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()}


def _unpack_array(d: Any, name: str) -> np.ndarray:
    if not isinstance(d, dict) or set(d) != {"nd", "shape", "data"}:
        raise ProtocolError(f"{name}: expected an array map {{nd, shape, data}}")
    dtype, shape, data = d["nd"], d["shape"], d["data"]
    if dtype not in DTYPES:
        raise ProtocolError(f"{name}: dtype {dtype!r} is not allowed")
    if not isinstance(shape, list) or len(shape) > MAX_NDIM \
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 1 << 24 for s in shape):
        raise ProtocolError(f"{name}: bad shape {str(shape)[:80]} (at most {MAX_NDIM} dimensions of 0..2^24)")
    if not isinstance(data, bytes):
        raise ProtocolError(f"{name}: array data must be bytes")
    dt = np.dtype(dtype).newbyteorder("<")
    n = math.prod(shape)  # Python integers: a declared shape cannot overflow into a match
    if len(data) != n * dt.itemsize:
        raise ProtocolError(f"{name}: {len(data)} bytes for shape {shape} of {dtype}")
    arr = np.frombuffer(data, dtype=dt).reshape(shape).astype(np.dtype(dtype), copy=True)
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ProtocolError(f"{name}: non-finite values")
    return arr


# --- messages ----------------------------------------------------------------------------------
@dataclass
class Message:
    SCHEMA: ClassVar[str] = ""

    def validate(self) -> None:  # per-message rules; raises ProtocolError
        pass


@dataclass
class Observation(Message):
    """One observation of a robot: a uint8 RGB image (H, W, 3) per camera, the state vector."""

    SCHEMA: ClassVar[str] = "vista.observation"
    robot_id: str
    seq: int
    t_ns: int
    state: np.ndarray          # (D,) float64: per arm xyz (m), quaternion xyzw, gripper (m)
    images: dict[str, np.ndarray] = field(default_factory=dict)
    task: str = ""
    embodiment: str = ""
    epoch: int = 0             # the robot process's start (ns): seq counts from 1 within an epoch

    def validate(self) -> None:
        check_id(self.robot_id, "robot_id")
        if self.state.ndim != 1 or self.state.dtype.kind != "f":
            raise ProtocolError("state must be a 1-D float array")
        for cam, img in self.images.items():
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ProtocolError(f"image {cam!r} must be uint8 (H, W, 3)")


@dataclass
class ActionChunk(Message):
    """H future targets for one robot: per step and arm a pose (xyz + quaternion xyzw) and gripper."""

    SCHEMA: ClassVar[str] = "vista.action_chunk"
    robot_id: str
    obs_seq: int
    t_start_ns: int            # time of step 0 (the observation's timestamp)
    dt_s: float                # seconds between steps
    poses: np.ndarray          # (H, A, 7) float64
    gripper: np.ndarray        # (H, A) float64
    model_version: str
    satellite_id: str = ""
    inference_ms: float = 0.0
    obs_received_ns: int = 0   # when the satellite received the observation (latency breakdown)
    published_ns: int = 0      # when the satellite published this chunk

    def validate(self) -> None:
        check_id(self.robot_id, "robot_id")
        if self.poses.ndim != 3 or self.poses.shape[2] != 7:
            raise ProtocolError("poses must be (H, A, 7)")
        if self.gripper.shape != self.poses.shape[:2]:
            raise ProtocolError("gripper must be (H, A) like poses")
        if not self.dt_s > 0:
            raise ProtocolError("dt_s must be positive")


@dataclass
class Command(Message):
    """One Cartesian target for a robot's queue."""

    SCHEMA: ClassVar[str] = "vista.command"
    robot_id: str
    seq: int
    t_ns: int                  # the control time this target is meant for
    poses: np.ndarray          # (A, 7) float64 xyz + quaternion xyzw
    gripper: np.ndarray        # (A,) float64
    model_version: str = ""
    source_t_ns: int = 0       # time of the observation behind the newest chunk used (latency)

    def validate(self) -> None:
        check_id(self.robot_id, "robot_id")
        if self.poses.ndim != 2 or self.poses.shape[1] != 7:
            raise ProtocolError("poses must be (A, 7)")
        if self.gripper.shape != (self.poses.shape[0],):
            raise ProtocolError("gripper must be (A,)")
        norms = np.linalg.norm(self.poses[:, 3:], axis=1)
        if np.any(norms < 1e-6):
            raise ProtocolError("quaternion of zero length")


@dataclass
class CommandReply(Message):
    SCHEMA: ClassVar[str] = "vista.command_reply"
    accepted: bool
    reason: str = ""
    queue_len: int = 0
    clamped: bool = False


@dataclass
class Health(Message):
    """A node's counters, published every ``health_period_s``. ``status`` holds only the fields
    :data:`HEALTH_FIELDS` names for the node's kind, each of its declared type (checked on receipt)."""

    SCHEMA: ClassVar[str] = "vista.health"
    node_id: str
    kind: str                  # "robot" | "satellite"
    t_ns: int
    status: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        check_id(self.node_id, "node_id")
        spec = HEALTH_FIELDS.get(self.kind)
        if spec is None:
            raise ProtocolError(f"health kind {self.kind!r} (robot or satellite)")
        unknown = sorted(set(self.status) - set(spec))
        if unknown:
            raise ProtocolError(f"health of a {self.kind}: unknown fields {unknown[:5]}")
        for name, value in self.status.items():
            problem = _health_value(spec[name], value)
            if problem:
                raise ProtocolError(f"health of a {self.kind}: {name} {problem}")


@dataclass
class ModelPublished(Message):
    SCHEMA: ClassVar[str] = "vista.model_published"
    name: str
    version: int
    path: str
    weights_sha256: str = ""
    stage: str = ""


#: each health field's type: int, float, str (``?`` allows null), ids (a list of identifiers),
#: counts (reason -> count), counts_by_id (identifier -> reason -> count)
_COUNTERS = ("received", "accepted", "rejected", "malformed", "clamped", "executed", "stale_dropped", "underruns",
             "queue_max", "observations", "queue_len")
HEALTH_FIELDS: dict[str, dict[str, str]] = {
    "robot": {**{k: "int" for k in _COUNTERS}, "max_executed_lateness_ms": "float", "reject_reasons": "counts",
              "control_hz": "float", "latency_ms_p50": "?float", "latency_ms_p99": "?float", "model_version": "str",
              "embodiment": "str"},
    "satellite": {"robots": "ids", "generation": "?int", "model_version": "?str", "batch_sizes": "counts",
                  "mean_batch": "float", "inference_ms_p50": "?float", "inference_ms_p99": "?float", "chunks_sent": "int",
                  "rejected_observations": "int", "rejected_by_robot": "counts_by_id", "infer_errors": "int", "reloads": "int",
                  "announcements": "int"},
}
_MAX_ENTRIES, _MAX_STR = 256, 256


def _health_value(kind: str, v: Any) -> str | None:
    """Why ``v`` is not of health type ``kind`` (None when it is)."""
    if kind.startswith("?"):
        if v is None:
            return None
        kind = kind[1:]
    if kind == "int":
        ok = isinstance(v, int) and not isinstance(v, bool) and -(1 << 62) < v < 1 << 62
    elif kind == "float":
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    elif kind == "str":
        ok = isinstance(v, str) and len(v) <= _MAX_STR
    elif kind == "ids":
        ok = isinstance(v, list) and len(v) <= _MAX_ENTRIES and all(isinstance(x, str) and _ID.match(x) for x in v)
    elif kind == "counts":
        ok = isinstance(v, dict) and len(v) <= _MAX_ENTRIES and all(
            isinstance(k, str) and len(k) <= _MAX_STR and _health_value("int", n) is None for k, n in v.items())
    elif kind == "counts_by_id":
        ok = isinstance(v, dict) and len(v) <= _MAX_ENTRIES and all(
            isinstance(k, str) and _ID.match(k) and _health_value("counts", c) is None for k, c in v.items())
    else:
        raise AssertionError(kind)
    return None if ok else f"must be {kind}, got {str(v)[:60]!r}"


SCHEMAS: dict[str, type[Message]] = {c.SCHEMA: c for c in (Observation, ActionChunk, Command, CommandReply, Health, ModelPublished)}
_ARRAY_FIELDS = {"state", "poses", "gripper"}
_TYPES: dict[str, tuple[type, ...]] = {"int": (int,), "str": (str,), "float": (float, int), "bool": (bool,)}


def encode(msg: Message) -> bytes:
    """Message -> msgpack bytes (validated first)."""
    msg.validate()
    body: dict[str, Any] = {"schema": msg.SCHEMA, "v": PROTOCOL_VERSION}
    for f in fields(msg):
        v = getattr(msg, f.name)
        if f.name in _ARRAY_FIELDS:
            v = _pack_array(np.asarray(v))
        elif f.name == "images":
            v = {k: _pack_array(np.asarray(im)) for k, im in v.items()}
        body[f.name] = v
    return msgpack.packb(body, use_bin_type=True)


def decode(data: bytes, expect: type[Message] | None = None, max_bytes: int = 64 << 20) -> Message:
    """msgpack bytes -> a validated message; :class:`ProtocolError` says what is wrong (any other
    failure while taking the message apart is reported as one too, never raised as such)."""
    try:
        return _decode(data, expect, max_bytes)
    except ProtocolError:
        raise
    except (ValueError, TypeError, OverflowError, KeyError, IndexError, MemoryError) as exc:
        raise ProtocolError(f"malformed: {type(exc).__name__}: {str(exc)[:120]}") from None


def _decode(data: bytes, expect: type[Message] | None, max_bytes: int) -> Message:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError("payload is not bytes")
    if len(data) > max_bytes:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {max_bytes}")
    try:
        body = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, max_bin_len=max_bytes)
    except Exception as exc:  # msgpack raises several types
        raise ProtocolError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(body, dict):
        raise ProtocolError("message is not a map")
    schema, version = body.pop("schema", None), body.pop("v", None)
    cls = SCHEMAS.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise ProtocolError(f"unknown schema {schema!r}")
    if expect is not None and cls is not expect:
        raise ProtocolError(f"expected {expect.SCHEMA}, got {schema}")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(f"{schema}: protocol version {version!r}, this node speaks {PROTOCOL_VERSION}")
    names = {f.name: f for f in fields(cls)}
    unknown = set(body) - set(names)
    if unknown:
        raise ProtocolError(f"{schema}: unknown fields {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for name, f in names.items():
        if name not in body:
            if f.default is not MISSING or f.default_factory is not MISSING:
                continue
            raise ProtocolError(f"{schema}: missing field {name!r}")
        v = body[name]
        if name in _ARRAY_FIELDS:
            v = _unpack_array(v, name)
            if v.dtype.kind != "f":
                raise ProtocolError(f"{schema}: {name} must be a float array")
        elif name == "images":
            if not isinstance(v, dict):
                raise ProtocolError("images must be a map camera -> array")
            v = {check_id(k, "camera"): _unpack_array(a, f"images[{k}]") for k, a in v.items()}
        elif name == "status":
            if not isinstance(v, dict):
                raise ProtocolError("status must be a map")
        else:
            want = _TYPES.get(f.type if isinstance(f.type, str) else getattr(f.type, "__name__", ""), None)
            if want is not None and (not isinstance(v, want) or (want == (int,) and isinstance(v, bool))):
                raise ProtocolError(f"{schema}: field {name!r} must be {f.type}, got {type(v).__name__}")
            if want == (float, int) and not np.isfinite(v):
                raise ProtocolError(f"{schema}: field {name!r} is not finite")
        kwargs[name] = v
    msg = cls(**kwargs)
    msg.validate()
    return msg


# --- satellite configuration (JSON, as the host sends it) --------------------------------------
@dataclass
class SatelliteConfig:
    """What the host tells a satellite: its robots, their shapes and the model to run."""

    satellite_id: str
    generation: int
    robots: list[dict[str, Any]]           # [{"robot_id", "embodiment", "arms", "control_hz", "task"}]
    model: dict[str, Any]                  # the YAML model config (see :mod:`vista_core.deploy.policies`)
    max_batch: int = 8
    max_skew_s: float = 0.25               # observations dated further ahead of the satellite's clock are refused
    max_age_s: float = 1.0                 # ... and older ones

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @staticmethod
    def from_json(data: bytes) -> "SatelliteConfig":
        try:
            d = json.loads(bytes(data).decode("utf-8"))
        except Exception as exc:
            raise ProtocolError(f"configuration is not JSON: {exc}") from None
        if not isinstance(d, dict):
            raise ProtocolError("configuration is not a JSON object")
        try:
            cfg = SatelliteConfig(satellite_id=check_id(d["satellite_id"], "satellite_id"), generation=int(d["generation"]),
                                  robots=list(d["robots"]), model=dict(d["model"]), max_batch=int(d.get("max_batch", 8)),
                                  max_skew_s=float(d.get("max_skew_s", 0.25)), max_age_s=float(d.get("max_age_s", 1.0)))
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise ProtocolError(f"configuration: {type(exc).__name__}: {exc}") from None
        if not (0 < cfg.max_skew_s < 60 and 0 < cfg.max_age_s < 600 and 1 <= cfg.max_batch <= 1024):
            raise ProtocolError("configuration: max_skew_s, max_age_s or max_batch out of range")
        for r in cfg.robots:
            if not isinstance(r, dict):
                raise ProtocolError("configuration: each robot is an object")
            check_id(r.get("robot_id", ""), "robot_id")
        return cfg
