"""The ArduPilot bridge (fc/ardupilot/hexlink.lua) in a real Lua 5.4 interpreter (lupa).

The script runs against a Python fake of exactly the ArduPilot bindings it uses, with the
signatures of ArduPilot's scripting docs (``scripting-docs.lua`` of the SITL build). The fake
fails the test when the script touches a binding or global it does not provide, calls a
method with ``.`` instead of ``:``, passes the wrong number of arguments or a float where the
binding takes an integer, or unpacks an integer that ArduPilot's 32-bit Lua cannot hold.
Its binding table (``SIGNATURES``) is checked against ``scripting-docs.lua`` when that file is
available (``$HEXLINK_ARDUPILOT_DOCS``, next to ``$HEXLINK_ARDUPILOT_SITL``, or
``../shared/ardupilot/``), and a static scan checks every ``name:method(`` in the script.

Frames are packed by pymavlink (MAVLink 2, system 1 / component 191 unless a test says
otherwise) and handed to the script the way ArduPilot's ``mavlink:receive_chan()`` does: as
the ``mavlink_message_t`` struct (checksum, magic, len, incompat, compat, seq, sysid, compid,
msgid[3], then the wire payload, MAVLink 2 zero-trimmed). The scheduler calls the script's
update ~210 times per second of fake time, as measured on SITL; the queue holds 25 frames and
drops new ones when full, as ArduPilot's does.
"""

from __future__ import annotations

import math
import os
import re
import struct
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

lua54 = pytest.importorskip("lupa.lua54", reason="lupa (with its Lua 5.4 module) is not installed")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "fc" / "ardupilot" / "hexlink.lua"

RUN_HZ = 210.0  # script runs per second measured on ArduCopter SITL with `return update, 1`
QUEUE_MAX = 25  # mavlink:init clamps the queue to this
MSG_ID = 139
PAYLOAD_LEN = 43  # the full SET_ACTUATOR_CONTROL_TARGET payload
TIME_USEC = 1_734_000_000_000_000  # a Unix-epoch µs stamp: far outside a 32-bit Lua integer
RELEASE_MS = 1  # an override of 1 ms: ArduPilot rounds it up to one of its loops, then its own outputs
GUIDED, LAND, BRAKE, LOITER = 4, 9, 17, 5  # ArduCopter mode numbers

#: The bindings the fake provides, with ArduPilot's parameter types (scripting-docs.lua).
#: "name:method" is called with ':', a bare name is a global function.
SIGNATURES: dict[str, list[tuple[str, str]]] = {
    "millis": [],
    "uint32_t_ud:toint": [],
    "mavlink:init": [
        ("msg_queue_length", "uint32_t_ud|integer|number"),
        ("num_rx_msgid", "uint32_t_ud|integer|number"),
    ],
    "mavlink:register_rx_msgid": [("msg_id", "number")],
    "mavlink:receive_chan": [],
    "param:add_table": [("table_key", "integer"), ("prefix", "string"), ("num_params", "integer")],
    "param:add_param": [
        ("table_key", "integer"),
        ("param_num", "integer"),
        ("name", "string"),
        ("default_value", "number"),
    ],
    "param:get": [("name", "string")],
    "arming:is_armed": [],
    "arming:disarm": [],
    "vehicle:set_mode": [("mode_number", "integer")],
    "vehicle:get_mode": [],
    "vehicle:get_likely_flying": [],
    "motors:get_throttle": [],
    "ahrs:get_roll_rad": [],
    "ahrs:get_pitch_rad": [],
    "ahrs:get_relative_position_NED_origin": [],
    "attitude_control:set_offset_roll_pitch": [("roll_deg", "number"), ("pitch_deg", "number")],
    "Vector3f_ud:x": [],
    "Vector3f_ud:y": [],
    "Vector3f_ud:z": [],
    "gcs:send_text": [("severity", "integer"), ("text", "string")],
    "gcs:send_named_float": [("name", "string"), ("value", "number")],
    "SRV_Channels:find_channel": [("function_num", "integer")],
    "SRV_Channels:set_output_pwm_chan_timeout": [("chan", "integer"), ("pwm", "integer"), ("timeout_ms", "integer")],
}
#: userdata the bindings return (not globals): made by the fake, their methods checked the same way
USERDATA = {"uint32_t_ud", "Vector3f_ud"}
BINDING_TABLES = sorted({k.split(":")[0] for k in SIGNATURES if ":" in k} - USERDATA)
#: local variables of the script that hold userdata, for the static scan of ``name:method(``
RECEIVER_TYPES = {"pos": "Vector3f_ud"}
#: Standard Lua that ArduPilot's interpreter provides and the script may use.
LUA_STD = [
    "string",
    "math",
    "table",
    "tostring",
    "tonumber",
    "assert",
    "error",
    "type",
    "pairs",
    "ipairs",
    "select",
    "setmetatable",
    "getmetatable",
    "pcall",
]


# --------------------------------------------------------------------------------------------
# scripting-docs.lua


def docs_path() -> Path | None:
    candidates = []
    if os.environ.get("HEXLINK_ARDUPILOT_DOCS"):
        candidates.append(Path(os.environ["HEXLINK_ARDUPILOT_DOCS"]))
    if os.environ.get("HEXLINK_ARDUPILOT_SITL"):
        candidates.append(Path(os.environ["HEXLINK_ARDUPILOT_SITL"]).parent / "scripting-docs.lua")
    candidates.append(ROOT.parent / "shared" / "ardupilot" / "scripting-docs.lua")
    return next((p for p in candidates if p.is_file()), None)


def parse_docs(text: str) -> dict[str, list[list[tuple[str, str]]]]:
    """Every documented function: "table:method" / "table.fn" / "fn" → its overloads, each a
    list of (parameter, type); the types come from the ``---@param`` lines just above it."""
    out: dict[str, list[list[tuple[str, str]]]] = {}
    params: list[tuple[str, str]] = []
    for line in text.splitlines():
        m = re.match(r"---@param\s+(\w+\??)\s+(\S+)", line)
        if m:
            params.append((m.group(1), m.group(2)))
            continue
        m = re.match(r"function\s+([\w.:]+)\s*\(([^)]*)\)", line)
        if m:
            names = [a.strip() for a in m.group(2).split(",") if a.strip()]
            by_name = {p.rstrip("?"): (p, t) for p, t in params}
            sig = [(by_name.get(n, (n, "any"))[0], by_name.get(n, (n, "any"))[1]) for n in names]
            out.setdefault(m.group(1), []).append(sig)
            params = []
        elif not line.startswith("---"):
            params = []
    return out


@pytest.fixture(scope="module")
def docs():
    p = docs_path()
    if p is None:
        pytest.skip("scripting-docs.lua not found (set HEXLINK_ARDUPILOT_DOCS or HEXLINK_ARDUPILOT_SITL)")
    return parse_docs(p.read_text())


def test_fake_bindings_are_ardupilot_bindings_with_their_signatures(docs):
    for name, sig in SIGNATURES.items():
        assert name in docs, f"{name} is faked but not in scripting-docs.lua"
        assert any(d == sig for d in docs[name]), f"{name}: fake takes {sig}, scripting-docs.lua says {docs[name]}"


def strip_lua(src: str) -> str:
    """The script without comments and string literals (for the static scan)."""
    src = re.sub(r"--\[\[.*?\]\]", "", src, flags=re.DOTALL)
    # a Lua quoted string ends on its line: an apostrophe in a comment ("ArduPilot's") must not
    # pair with one lines further down and swallow the code between
    src = re.sub(r'"(?:\\.|[^"\\\n])*"', '""', src)
    src = re.sub(r"'(?:\\.|[^'\\\n])*'", "''", src)
    return re.sub(r"--[^\n]*", "", src)


def test_every_method_call_in_the_script_is_documented(docs):
    code = strip_lua(SCRIPT.read_text())
    calls = {
        (RECEIVER_TYPES.get(obj, obj), method)
        for obj, method in re.findall(r"\b([A-Za-z_]\w*)\s*:\s*([A-Za-z_]\w*)\s*\(", code)
    }
    # millis():toint() -- the receiver is the uint32_t_ud millis() returns
    calls |= {("uint32_t_ud", m) for m in re.findall(r"\)\s*:\s*([A-Za-z_]\w*)\s*\(", code)}
    assert calls, "the scan found no method calls at all"
    for obj, method in sorted(calls):
        assert f"{obj}:{method}" in docs, f"the script calls {obj}:{method}, which scripting-docs.lua does not list"
        assert f"{obj}:{method}" in SIGNATURES, f"the script calls {obj}:{method}, which the fake does not provide"


# --------------------------------------------------------------------------------------------
# frames as receive_chan() returns them


def wire_frame(controls, src=(1, 191), target=(1, 1), group=0, time_usec=TIME_USEC, seq=0) -> bytes:
    """A MAVLink 2 SET_ACTUATOR_CONTROL_TARGET as pymavlink puts it on the wire."""
    codec = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    codec.seq = seq % 256
    msg = mav.MAVLink_set_actuator_control_target_message(time_usec, group, target[0], target[1], list(controls))
    return bytes(msg.pack(codec))


def as_struct(wire: bytes, junk_after: int = 0) -> bytes:
    """ArduPilot's mavlink_message_t for a wire frame: checksum, magic, len, incompat, compat,
    seq, sysid, compid, msgid[3], payload (as trimmed on the wire); ``junk_after`` bytes of 0xA5
    after the payload play the rest of the struct, which the script must not read."""
    assert wire[0] == 0xFD, "MAVLink 2 frames only"
    n = wire[1]
    payload = wire[10 : 10 + n]
    (crc,) = struct.unpack("<H", wire[10 + n : 12 + n])
    head = struct.pack("<HBBBBBBB", crc, wire[0], n, wire[2], wire[3], wire[4], wire[5], wire[6]) + wire[7:10]
    return head + payload + b"\xa5" * junk_after


def test_struct_layout_round_trips_to_pymavlinks_fields():
    """The frame helper against pymavlink's own decoder and field order (not against the script)."""
    cls = mav.MAVLink_set_actuator_control_target_message
    assert cls.ordered_fieldnames == ["time_usec", "controls", "group_mlx", "target_system", "target_component"]
    assert cls.unpacker.format == "<Q8fBBB" and struct.calcsize(cls.unpacker.format) == PAYLOAD_LEN
    controls = [0.25, 0.5, 0.0, 1.0, 0.125, 0.75, 0.0, 0.0]
    wire = wire_frame(controls, target=(1, 0))
    decoded = mav.MAVLink(None).parse_char(wire)
    assert decoded.controls == controls and decoded.target_component == 0
    s = as_struct(wire)
    _, magic, n, _, _, _, sysid, compid = struct.unpack("<HBBBBBBB", s[:9])
    msgid = int.from_bytes(s[9:12], "little")
    assert (magic, sysid, compid, msgid) == (0xFD, 1, 191, MSG_ID)
    assert n == PAYLOAD_LEN - 1, f"target_component 0 is trimmed on the wire: len {n}"
    fields = struct.unpack("<Q8fBBB", s[12 : 12 + n].ljust(PAYLOAD_LEN, b"\0"))
    assert fields[0] == TIME_USEC and list(fields[1:9]) == controls and fields[9:] == (0, 1, 0)


# --------------------------------------------------------------------------------------------
# the fake ArduPilot


class BindingViolation(AssertionError):
    pass


LUA_PRELUDE = r"""
local py_call, violation, bindings, std_names = ...
-- uint32_t_ud: only the documented methods
local U32 = {}
U32.__index = function(t, k)
  if k == "toint" then return function(self) return rawget(self, "v") end end
  if k == "tofloat" then return function(self) return rawget(self, "v") + 0.0 end end
  violation("uint32_t_ud:" .. tostring(k)); error("uint32_t_ud has no " .. tostring(k))
end
local function u32(v) return setmetatable({v = v}, U32) end
-- Vector3f_ud: x(), y(), z() through the checked call path (a '.' call or an argument fails)
local V3 = {}
V3.__index = function(t, k)
  if k == "x" or k == "y" or k == "z" then
    return function(self, ...) return py_call("Vector3f_ud:" .. k, self == t, ...) and rawget(t, k .. "_") end
  end
  violation("Vector3f_ud:" .. tostring(k)); error("Vector3f_ud has no " .. tostring(k))
end
local function v3(x, y, z) return setmetatable({x_ = x, y_ = y, z_ = z}, V3) end

local function binding(name)
  local t = {}
  setmetatable(t, {
    __index = function(tbl, k)
      local qual = name .. ":" .. tostring(k)
      if not bindings[qual] then violation(qual); error("binding " .. qual .. " not provided") end
      return function(self, ...) return py_call(qual, self == tbl, ...) end
    end,
    __newindex = function(_, k) violation("assignment to " .. name .. "." .. tostring(k)); error("read-only") end,
  })
  return t
end

-- string.unpack with ArduPilot's 32-bit integers
local real_unpack = string.unpack
local function unpack32(fmt, s, pos)
  local r = table.pack(real_unpack(fmt, s, pos))
  for i = 1, r.n - 1 do
    local v = r[i]
    if math.type(v) == "integer" and (v > 0x7FFFFFFF or v < -0x80000000) then
      violation("string.unpack integer " .. tostring(v) .. " exceeds 32 bits")
      error(string.format("%d-byte integer does not fit into Lua Integer", 8))
    end
  end
  return table.unpack(r, 1, r.n)
end
local string_proxy = setmetatable({unpack = unpack32}, {__index = string})

local provided = {millis = function(...) return u32(py_call("millis", true, ...)) end, string = string_proxy}
for _, n in ipairs({%s}) do provided[n] = binding(n) end
-- a binding that returns a Vector3f_ud or nil: the fake returns a table {x, y, z} or nil
local ahrs_binding = provided.ahrs
local ahrs_proxy = {}
setmetatable(ahrs_proxy, {__index = function(_, k)
  local f = ahrs_binding[k]
  return function(self, ...)
    -- a '.' call passes something else as self: the binding sees it as such
    local r = f(self == ahrs_proxy and ahrs_binding or self, ...)
    if k == "get_relative_position_NED_origin" and r ~= nil then return v3(r[1], r[2], r[3]) end
    return r
  end
end})
provided.ahrs = ahrs_proxy
local env = setmetatable({}, {__index = function(_, k)
  if provided[k] ~= nil then return provided[k] end
  if std_names[k] then return _G[k] end
  violation("global " .. tostring(k)); error("global " .. tostring(k) .. " is not provided")
end})
return env, u32
"""


@dataclass
class Call:
    t_ms: int
    name: str
    args: tuple


@dataclass
class FakeArduPilot:
    """State and call log of the fake bindings; ``functions`` maps SERVOn_FUNCTION → channel (0-based)."""

    params: dict[str, float] = field(
        default_factory=lambda: {"MAV_SYSID": 1.0, "MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0}
    )
    functions: dict[int, int] = field(default_factory=lambda: {33 + i: i for i in range(6)})
    armed: bool = True
    set_mode_ok: bool = True
    #: modes set_mode accepts (None: all, while set_mode_ok)
    modes_ok: set | None = None
    mode: int = 4  # GUIDED, the mode hexlink flies in
    likely_flying: bool = True
    throttle: float = 0.3  # ArduPilot's own throttle (motors:get_throttle), 0..1
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    #: attitude_control:set_offset_roll_pitch calls, (roll°, pitch°) each
    offsets: list = field(default_factory=list)
    position_ned_m: tuple | None = (0.0, 0.0, -2.0)
    now_ms: float = 1000.0
    queue: deque = field(default_factory=deque)
    queue_max: int | None = None
    dropped: int = 0
    delivered: int = 0
    calls: list[Call] = field(default_factory=list)
    registered: set = field(default_factory=set)
    param_tables: dict = field(default_factory=dict)
    u32: object = None
    lua_table: object = None

    def call(self, name: str, colon: bool, *args):
        if name not in SIGNATURES:
            raise BindingViolation(f"the script called {name}, which the fake does not provide")
        if ":" in name and not colon:
            raise BindingViolation(f"{name} called with '.' instead of ':'")
        sig = SIGNATURES[name]
        required = [p for p, _ in sig if not p.endswith("?")]
        if not len(required) <= len(args) <= len(sig):
            raise BindingViolation(f"{name} takes {len(sig)} arguments ({sig}), got {len(args)}: {args}")
        for (pname, ptype), value in zip(sig, args):
            kinds = ptype.split("|")
            if value is None and pname.endswith("?"):
                continue
            ok = (
                ("integer" in kinds and isinstance(value, int) and not isinstance(value, bool))
                or ("number" in kinds and isinstance(value, (int, float)) and not isinstance(value, bool))
                or ("string" in kinds and isinstance(value, str))
                or ("boolean" in kinds and isinstance(value, bool))
            )
            if not ok:
                raise BindingViolation(f"{name}: {pname} must be {ptype}, got {value!r}")
        self.calls.append(Call(int(self.now_ms), name, args))
        return getattr(self, "b_" + name.replace(":", "_"))(*args)

    # bindings ---------------------------------------------------------------------------
    def b_millis(self):
        return int(self.now_ms)

    def b_mavlink_init(self, queue_len, n_ids):
        self.queue_max = min(int(queue_len), QUEUE_MAX)

    def b_mavlink_register_rx_msgid(self, msg_id):
        if msg_id in self.registered:
            return False
        self.registered.add(msg_id)
        return True

    def b_mavlink_receive_chan(self):
        if not self.queue:
            return None
        self.delivered += 1
        return self.queue.popleft(), 0, self.u32(int(self.now_ms))

    def b_param_add_table(self, key, prefix, n):
        if key in self.param_tables:
            return False
        self.param_tables[key] = (prefix, n)
        return True

    def b_param_add_param(self, key, num, name, default):
        prefix, n = self.param_tables[key]
        if not 1 <= num <= n:
            return False
        self.params.setdefault(prefix + name, float(default))  # a stored value wins, as in ArduPilot
        return True

    def b_param_get(self, name):
        return self.params.get(name)

    def b_arming_is_armed(self):
        return self.armed

    def b_arming_disarm(self):
        was, self.armed = self.armed, False
        return was

    def b_vehicle_set_mode(self, mode):
        ok = self.set_mode_ok and (self.modes_ok is None or mode in self.modes_ok)
        if ok:
            self.mode = mode
        return ok

    def b_vehicle_get_mode(self):
        return self.mode

    def b_vehicle_get_likely_flying(self):
        return self.likely_flying

    def b_motors_get_throttle(self):
        return self.throttle

    def b_ahrs_get_roll_rad(self):
        return self.roll_rad

    def b_ahrs_get_pitch_rad(self):
        return self.pitch_rad

    def b_attitude_control_set_offset_roll_pitch(self, roll_deg, pitch_deg):
        self.offsets.append((float(roll_deg), float(pitch_deg)))

    def b_ahrs_get_relative_position_NED_origin(self):
        if self.position_ned_m is None:
            return None
        return self.lua_table(*self.position_ned_m)

    def b_Vector3f_ud_x(self):
        return True

    b_Vector3f_ud_y = b_Vector3f_ud_z = b_Vector3f_ud_x

    def b_gcs_send_text(self, severity, text):
        if len(text) > 50:
            raise BindingViolation(f"STATUSTEXT longer than 50 characters arrives split: {text!r}")

    def b_gcs_send_named_float(self, name, value):
        if len(name) > 10:
            raise BindingViolation(f"NAMED_VALUE_FLOAT name longer than 10: {name!r}")

    def b_SRV_Channels_find_channel(self, function):
        return self.functions.get(function)

    def b_SRV_Channels_set_output_pwm_chan_timeout(self, chan, pwm, timeout_ms):
        if not 0 <= chan < 32 or not 0 < timeout_ms:
            raise BindingViolation(f"set_output_pwm_chan_timeout({chan}, {pwm}, {timeout_ms})")

    # helpers ----------------------------------------------------------------------------
    def of(self, name: str) -> list[Call]:
        return [c for c in self.calls if c.name == name]

    def texts(self) -> list[str]:
        return [c.args[1] for c in self.of("gcs:send_text")]

    def outputs(self) -> list[Call]:
        """Every override written, releases included."""
        return self.of("SRV_Channels:set_output_pwm_chan_timeout")

    def passed(self) -> list[Call]:
        """The overrides that pass a frame (timeout HXL_TIMEOUT_MS), not the 1 ms releases."""
        return [c for c in self.outputs() if c.args[2] != RELEASE_MS]

    def releases(self) -> list[Call]:
        return [c for c in self.outputs() if c.args[2] == RELEASE_MS]

    def named(self, name: str) -> list[Call]:
        return [c for c in self.of("gcs:send_named_float") if c.args[0] == name]


class Bridge:
    """The script in lupa against FakeArduPilot, with ArduPilot's scheduling and queue."""

    def __init__(self, fake: FakeArduPilot | None = None, source: str | None = None):
        self.fake = fake or FakeArduPilot()
        self.violations: list[str] = []
        self.lua = lua54.LuaRuntime(unpack_returned_tuples=True, encoding="latin-1")
        prelude = LUA_PRELUDE.replace("%s", ", ".join(f'"{n}"' for n in BINDING_TABLES))
        std = self.lua.table_from({n: True for n in LUA_STD})
        bindings = self.lua.table_from({k: True for k in SIGNATURES})
        env, self.fake.u32 = self.lua.execute(prelude, self.fake.call, self.violations.append, bindings, std)
        self.fake.lua_table = self.lua.table
        chunk = self.lua.globals().load(source or SCRIPT.read_text(), "=hexlink.lua", "t", env)
        assert chunk is not None, "the script does not compile"
        self.fn, self.delay_ms = self._checked(chunk)
        self.runs = 0

    def _checked(self, fn):
        try:
            result = fn()
        except Exception as e:
            raise AssertionError(f"the script raised: {e}; binding violations: {self.violations}") from e
        assert not self.violations, f"binding violations: {self.violations}"
        return result

    def run(self) -> None:
        """One scheduled run: call update, keep what it returns."""
        fn, delay = self._checked(self.fn)
        assert fn is not None, "update did not reschedule itself"
        self.fn, self.delay_ms = fn, delay
        self.runs += 1

    def send(self, controls, **kw) -> bool:
        """Queue a frame (struct layout); False when the 25-frame queue was full (dropped)."""
        junk = kw.pop("junk_after", 0)
        data = as_struct(wire_frame(controls, **kw), junk_after=junk)
        if self.fake.queue_max is not None and len(self.fake.queue) >= self.fake.queue_max:
            self.fake.dropped += 1
            return False
        self.fake.queue.append(data)
        return True

    def send_target(
        self, x: float, y: float, z: float, src=(1, 191), frame: int = 1, type_mask: int = 0b0000_1111_1111_1000
    ):
        """Queue the daemon's mirrored GUIDED target (SET_POSITION_TARGET_LOCAL_NED, struct layout)."""
        codec = mav.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
        msg = mav.MAVLink_set_position_target_local_ned_message(
            123, 1, 1, frame, type_mask, x, y, z, 0, 0, 0, 0, 0, 0, 0.0, 0
        )
        self.fake.queue.append(as_struct(bytes(msg.pack(codec))))

    def advance(self, ms: float, frames=None, frame_hz: float = 0.0, run_hz: float = RUN_HZ) -> None:
        """Let ``ms`` of fake time pass: frames from ``frames(k)`` (controls or None = none) at
        ``frame_hz``, runs at ``run_hz``, in time order."""
        end = self.fake.now_ms + ms
        next_run = getattr(self, "_next_run", self.fake.now_ms)
        next_frame = getattr(self, "_next_frame", self.fake.now_ms)
        k = getattr(self, "_k", 0)
        while True:
            t_frame = next_frame if frame_hz > 0 else math.inf
            t = min(next_run, t_frame)
            if t > end:
                break
            self.fake.now_ms = t
            if t_frame <= next_run:
                c = frames(k) if frames else None
                if c is not None:
                    self.send(c)
                k += 1
                next_frame += 1000.0 / frame_hz
            else:
                self.run()
                next_run += max(1000.0 / run_hz, self.delay_ms)
        self.fake.now_ms = end
        self._next_run, self._next_frame, self._k = next_run, next_frame, k


def pwm_of(outputs: list[Call]) -> dict[int, int]:
    """Channel (0-based) → last PWM written."""
    return {c.args[0]: c.args[1] for c in outputs}


HOVER = [0.5] * 6 + [0.0, 0.0]


# --------------------------------------------------------------------------------------------
# tests


def test_loads_registers_and_reschedules_within_2_ms():
    b = Bridge()
    f = b.fake
    assert f.queue_max == QUEUE_MAX and f.registered == {MSG_ID, 84}
    assert f.param_tables == {87: ("HXL_", 10)}
    assert {k: v for k, v in f.params.items() if k.startswith("HXL_")} == {
        "HXL_ENABLE": 1.0,
        "HXL_TIMEOUT_MS": 100.0,
        "HXL_SYSID": 1.0,
        "HXL_COMPID": 191.0,
        "HXL_ACTION": 3.0,
        "HXL_MODE": 4.0,
        "HXL_HOLD_S": 10.0,
        "HXL_TILT_DEG": 40.0,
        "HXL_DIST_M": 2.0,
        "HXL_BAD_N": 5.0,
    }
    assert 0 < b.delay_ms <= 2
    b.run()
    assert 0 < b.delay_ms <= 2, f"update reschedules at {b.delay_ms} ms"
    assert f.texts() == ["hexlink: bridge loaded"]


def test_pwm_on_an_arbitrary_motor_layout():
    # Motor1 on SERVO7, Motor2 on SERVO1, Motor3 on SERVO12, ..., PWM range 1100..1900
    layout = {33: 6, 34: 0, 35: 11, 36: 2, 37: 9, 38: 4}
    f = FakeArduPilot(functions=layout, params={"MAV_SYSID": 1.0, "MOT_PWM_MIN": 1100.0, "MOT_PWM_MAX": 1900.0})
    b = Bridge(f)
    controls = [0.0, 0.125, 0.25, 0.5, 0.75, 1.0, 0.9, 0.9]
    b.send(controls)
    b.run()
    # expected: 1100 + u * 800, by hand
    assert pwm_of(f.outputs()) == {6: 1100, 0: 1200, 11: 1300, 2: 1500, 9: 1700, 4: 1900}
    assert all(c.args[2] == 100 for c in f.outputs()), "override timeout = HXL_TIMEOUT_MS"
    assert f.texts()[-1] == "hexlink: passing 1/191 on SERVO7,1,12,3,10,5"


def test_rounding_to_the_nearest_microsecond():
    f = FakeArduPilot()
    b = Bridge(f)
    # float32 of each value, times 1000, rounded: 0.3 → 300.0000119 → 1300; 0.0004 → 1000; 0.0006 → 1001;
    # 0.9995 is 0.99949997 in float32 → 1999.49997 → 1999
    controls = [0.3, 0.0004, 0.0006, 0.9995, 0.33333334, 0.6666667, 0, 0]
    b.send(controls)
    b.run()
    expected = {
        i: 1000 + math.floor(struct.unpack("<f", struct.pack("<f", u))[0] * 1000 + 0.5)
        for i, u in enumerate(controls[:6])
    }
    assert pwm_of(f.outputs()) == expected == {0: 1300, 1: 1000, 2: 1001, 3: 1999, 4: 1333, 5: 1667}


def test_clamped_to_the_pwm_range():
    f = FakeArduPilot()
    b = Bridge(f)
    b.send([-0.5, 1.5, -1e30, 1e30, 0.0, 1.0, 0, 0])
    b.run()
    assert pwm_of(f.outputs()) == {0: 1000, 1: 2000, 2: 1000, 3: 2000, 4: 1000, 5: 2000}


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_frame_is_dropped_and_never_reaches_an_output(bad):
    f = FakeArduPilot()
    b = Bridge(f)
    b.send(HOVER)
    b.advance(5)
    before = len(f.outputs())
    assert pwm_of(f.outputs()) == {i: 1500 for i in range(6)}
    controls = [0.25, 0.25, bad, 0.25, 0.25, 0.25, 0, 0]
    for _ in range(10):
        b.send(controls)
        b.advance(5)
    assert len(f.passed()) == before, "a frame with a non-finite control was written (in part)"
    assert all(isinstance(c.args[1], int) and 1000 <= c.args[1] <= 2000 for c in f.outputs())
    assert "hexlink: ignored 1/191: control 2 not finite" in f.texts()
    # more than HXL_BAD_N (5) of them in a row: the envelope's take-over (hold), the overrides
    # released with the last good PWM
    assert [c.args[0] for c in f.of("vehicle:set_mode")] == [BRAKE], f.texts()
    assert "hexlink: 6 bad frames: hold 10 s" in f.texts(), f.texts()
    assert {c.args[1] for c in f.releases()} == {1500}


@pytest.mark.parametrize(
    "kw, text",
    [
        ({"src": (2, 191)}, "hexlink: ignored 2/191: not HXL_SYSID/COMPID"),
        ({"src": (1, 190)}, "hexlink: ignored 1/190: not HXL_SYSID/COMPID"),
        ({"target": (2, 1)}, "hexlink: ignored 1/191: target 2/1"),
        ({"target": (1, 191)}, "hexlink: ignored 1/191: target 1/191"),
        ({"group": 1}, "hexlink: ignored 1/191: group 1"),
    ],
)
def test_wrong_sender_target_or_group_is_ignored_with_a_rate_limited_text(kw, text):
    f = FakeArduPilot()
    b = Bridge(f)
    sent = 0
    for _ in range(3000 // 4):  # 3 s at 250 Hz
        sent += b.send(HOVER, **kw)
        b.advance(4)
    assert sent == 750 and f.delivered == 750
    assert f.outputs() == [], "a rejected frame reached an output"
    rejections = [t for t in f.texts() if "ignored" in t]
    assert rejections == [text], f"one text per 5 s: {rejections}"
    for _ in range(2500 // 4):  # past the 5 s limit: the next text counts what was not said
        b.send(HOVER, **kw)
        b.advance(4)
    rejections = [t for t in f.texts() if "ignored" in t]
    assert len(rejections) == 2 and re.fullmatch(re.escape(text) + r" \+\d+", rejections[1]), rejections
    assert f.outputs() == [] and not f.of("arming:disarm") and not f.of("vehicle:set_mode")


def test_configured_sender_and_component_0_target_accepted():
    f = FakeArduPilot()
    f.params.update({"HXL_SYSID": 42.0, "HXL_COMPID": 200.0, "MAV_SYSID": 7.0})
    b = Bridge(f)
    b.send(HOVER, src=(1, 191), target=(7, 1))
    b.run()
    assert f.outputs() == [] and "hexlink: ignored 1/191: not HXL_SYSID/COMPID" in f.texts()
    b.send(HOVER, src=(42, 200), target=(7, 0))
    b.run()
    assert pwm_of(f.outputs()) == {i: 1500 for i in range(6)}


def test_zero_trimmed_payload_is_padded_and_bytes_past_len_are_not_read():
    f = FakeArduPilot()
    b = Bridge(f)
    controls = [0.0] * 8
    wire = wire_frame(controls, target=(1, 0))
    assert wire[1] == PAYLOAD_LEN - 1, "pymavlink trims the zero target_component"
    # the struct's bytes past len are 0xA5 here: read as target_component they would be 165
    b.send(controls, target=(1, 0), junk_after=PAYLOAD_LEN)
    b.send([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], target=(1, 0))
    b.run()
    assert pwm_of(f.outputs()) == {i: 1000 for i in range(6)}
    assert not [t for t in f.texts() if "ignored" in t], f.texts()


def test_time_usec_is_never_unpacked_as_a_64_bit_integer():
    # a script that unpacks time_usec (as 'I8' or 'J') must fail under the 32-bit check
    src = SCRIPT.read_text().replace(
        'string.unpack("<ffffffffBBB", payload, CONTROLS_OFFSET)',
        'select(2, string.unpack("<I8ffffffffBBB", payload, 1))',
    )
    assert src != SCRIPT.read_text(), "the mutation did not apply"
    b = Bridge(source=src)
    b.send(HOVER)
    with pytest.raises(AssertionError, match="does not fit into Lua Integer"):
        b.run()
    # and the real script passes the same frame
    b = Bridge()
    b.send(HOVER)
    b.run()
    assert len(b.fake.outputs()) == 6


def test_disarmed_no_output_at_all_then_passing_once_armed():
    f = FakeArduPilot(armed=False)
    b = Bridge(f)
    b.advance(2000, frames=lambda k: HOVER, frame_hz=250)
    assert f.delivered == 500 and f.outputs() == [], "an output while disarmed"
    assert not any("passing" in t for t in f.texts())
    assert not f.of("arming:disarm") and not f.of("vehicle:set_mode"), "timeout action while never passing"
    f.armed = True
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    assert f.outputs() and [t for t in f.texts() if "passing" in t] == ["hexlink: passing 1/191 on SERVO1,2,3,4,5,6"]
    # disarmed by someone else in flight: outputs stop at once, no timeout action
    f.armed = False
    n = len(f.passed())
    b.advance(500, frames=lambda k: HOVER, frame_hz=250)
    assert len(f.passed()) == n and "hexlink: disarmed: stopped passing" in f.texts()
    # the last override is cut to one loop at MOT_PWM_MIN: an override applies even disarmed
    assert [(c.args[1], c.args[2]) for c in f.releases()] == [(1000, RELEASE_MS)] * 6
    assert not f.of("arming:disarm") and [c.args[1] for c in f.named("HXL_PASS")] == [1, 0]


def stream_then_stop(b: Bridge, stop_after_ms: float = 500, then_ms: float = 1000):
    b.advance(stop_after_ms, frames=lambda k: HOVER, frame_hz=250)
    b.advance(then_ms)
    return b.fake.passed()[-1].t_ms  # the run that took the last frame


def test_timeout_disarms_once_and_says_so():
    f = FakeArduPilot()
    f.params["HXL_ACTION"] = 1.0
    b = Bridge(f)
    last = stream_then_stop(b)
    disarms = f.of("arming:disarm")
    assert len(disarms) == 1, f"disarm called {len(disarms)} times"
    gap = disarms[0].t_ms - last
    assert 100 <= gap <= 100 + 1000 / RUN_HZ + 1, f"disarm {gap} ms after the last frame (timeout 100 ms)"
    assert [t for t in f.texts() if "no frame" in t] == [f"hexlink: no frame for {gap} ms: disarming"]
    assert not f.armed and not f.of("vehicle:set_mode")
    assert all(c.t_ms <= last for c in f.passed()), "an output after the stream stopped"


def test_timeout_land_once_until_the_pilot_selects_the_hexlink_mode_again():
    f = FakeArduPilot()
    f.params["HXL_ACTION"] = 2.0
    b = Bridge(f)
    stream_then_stop(b)
    modes = f.of("vehicle:set_mode")
    assert [c.args for c in modes] == [(9,)] and f.mode == 9 and f.armed and not f.of("arming:disarm")
    assert next(t for t in f.texts() if "no frame" in t).endswith("ms: LAND")
    n = len(f.passed())
    b.advance(500, frames=lambda k: HOVER, frame_hz=250)  # frames return: LAND keeps control
    assert len(f.passed()) == n and len(f.of("vehicle:set_mode")) == 1
    f.mode = GUIDED  # the pilot hands back
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    assert len(f.passed()) > n


def test_timeout_land_refused_disarms():
    f = FakeArduPilot(set_mode_ok=False)
    f.params["HXL_ACTION"] = 2.0
    b = Bridge(f)
    stream_then_stop(b)
    assert len(f.of("vehicle:set_mode")) == 1 and len(f.of("arming:disarm")) == 1 and not f.armed
    assert f.releases() and {c.args[1] for c in f.releases()} == {1500}
    assert any(t.endswith("LAND failed, disarm") for t in f.texts()), f.texts()


def test_timeout_none_falls_back_and_resumes():
    f = FakeArduPilot()
    f.params["HXL_ACTION"] = 0.0
    b = Bridge(f)
    stream_then_stop(b)
    assert not f.of("arming:disarm") and not f.of("vehicle:set_mode") and f.armed
    assert any(t.endswith("ms: outputs to ArduPilot") for t in f.texts()), f.texts()
    n = len(f.outputs())
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    assert len(f.outputs()) > n and len([t for t in f.texts() if "passing" in t]) == 2


def test_timeout_in_the_air_holds_in_brake_then_lands_after_hxl_hold_s():
    """The default (HXL_ACTION 3): ArduPilot's BRAKE holds where the vehicle is (no pilot input
    needed, GUIDED targets ignored), LAND after HXL_HOLD_S; the motors are released within one
    ArduPilot loop with the last PWM, and the daemon told at once."""
    f = FakeArduPilot()
    f.params["HXL_HOLD_S"] = 3.0
    b = Bridge(f)
    last = stream_then_stop(b, then_ms=500)
    modes = f.of("vehicle:set_mode")
    assert [c.args[0] for c in modes] == [BRAKE] and f.armed and not f.of("arming:disarm"), f.texts()
    gap = modes[0].t_ms - last
    assert 100 <= gap <= 100 + 1000 / RUN_HZ + 1, f"hold {gap} ms after the last frame (timeout 100 ms)"
    assert f"hexlink: no frame for {gap} ms: hold 3 s" in f.texts(), f.texts()
    rel = f.releases()
    assert len(rel) == 6 and {c.t_ms for c in rel} == {modes[0].t_ms} and {c.args[1] for c in rel} == {1500}
    assert [c.args[1] for c in f.named("HXL_PASS")] == [1, 0]
    b.advance(2300)  # 2.7 s after the hold began: still BRAKE
    assert f.mode == BRAKE and len(f.of("vehicle:set_mode")) == 1
    b.advance(400, frames=lambda k: HOVER, frame_hz=250)  # frames are back: BRAKE keeps control
    assert f.mode == LAND and [c.args[0] for c in f.of("vehicle:set_mode")] == [BRAKE, LAND]
    land = f.of("vehicle:set_mode")[1].t_ms
    assert 3000 <= land - modes[0].t_ms <= 3000 + 1000 / RUN_HZ + 1, land - modes[0].t_ms
    assert "hexlink: hold over: LAND" in f.texts()
    assert all(c.t_ms <= last for c in f.passed()), "passing again outside HXL_MODE"


def test_hold_zero_lands_at_once_and_brake_refused_lands():
    for params, fake_kw in [({"HXL_HOLD_S": 0.0}, {}), ({}, {"modes_ok": {LAND}})]:
        f = FakeArduPilot(**fake_kw)
        f.params.update(params)
        b = Bridge(f)
        stream_then_stop(b)
        assert f.mode == LAND and f.armed and not f.of("arming:disarm"), (params, fake_kw, f.texts())
        assert any(t.endswith(": LAND") for t in f.texts()), f.texts()


def test_on_the_ground_the_take_over_disarms():
    """ArduPilot's land detector says not flying: hold or LAND would only disarm later; disarm now."""
    for action in (2.0, 3.0):
        f = FakeArduPilot(likely_flying=False)
        f.params["HXL_ACTION"] = action
        b = Bridge(f)
        stream_then_stop(b)
        assert not f.armed and not f.of("vehicle:set_mode"), f.texts()
        assert any(t.endswith("ms: disarming") for t in f.texts())
        assert {c.args[1] for c in f.releases()} == {1000}, "released at MOT_PWM_MIN"


def test_the_pilot_leaving_the_hexlink_mode_stops_passing_at_once_and_hands_back():
    f = FakeArduPilot()
    b = Bridge(f)
    b.advance(500, frames=lambda k: HOVER, frame_hz=250)
    switch_at = f.now_ms
    f.mode = LOITER  # the pilot's RC switch (or a ground station)
    b.advance(1000, frames=lambda k: [0.9] * 6 + [0, 0], frame_hz=250)  # the daemon keeps sending
    after = [c for c in f.passed() if c.t_ms >= switch_at]
    assert after == [], "a frame passed after the switch"
    rel = f.releases()
    assert len(rel) == 6 and rel[0].t_ms - switch_at <= 1000 / RUN_HZ + 1, "released at the first run after"
    assert f"hexlink: mode {LOITER}: motors to ArduPilot" in f.texts()
    assert not f.of("vehicle:set_mode") and not f.of("arming:disarm"), "the pilot's mode flies: no action"
    # hand-back: the daemon is told (HXL_PASS 1) in the same run the first frame passes again
    f.mode = GUIDED
    back_at = f.now_ms
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    resumed = [c for c in f.passed() if c.t_ms >= back_at]
    assert resumed and pwm_of(resumed) == {i: 1500 for i in range(6)}
    pass_calls = f.named("HXL_PASS")
    assert [c.args[1] for c in pass_calls] == [1, 0, 1] and pass_calls[-1].t_ms == resumed[0].t_ms
    assert f.calls.index(pass_calls[-1]) < f.calls.index(resumed[0]), "told before the first override"


def test_the_pilot_taking_another_mode_during_the_hold_cancels_the_land():
    f = FakeArduPilot()
    f.params["HXL_HOLD_S"] = 2.0
    b = Bridge(f)
    stream_then_stop(b, then_ms=300)
    assert f.mode == BRAKE
    f.mode = LOITER
    b.advance(3000)
    assert [c.args[0] for c in f.of("vehicle:set_mode")] == [BRAKE] and f.mode == LOITER


@pytest.mark.parametrize("roll_deg, pitch_deg, trips", [(30.0, 30.0, True), (30.0, 25.0, False), (0.0, 41.0, True)])
def test_tilt_beyond_hxl_tilt_deg_takes_over(roll_deg, pitch_deg, trips):
    """Tilt = angle between body z and the vertical: cos(tilt) = cos(roll)·cos(pitch). By hand:
    30°/25° is acos(0.8660 × 0.9063) = 38.3°, under HXL_TILT_DEG 40; 30°/30° is 41.4°, over."""
    tilt = math.degrees(math.acos(math.cos(math.radians(roll_deg)) * math.cos(math.radians(pitch_deg))))
    f = FakeArduPilot()
    b = Bridge(f)
    b.advance(300, frames=lambda k: HOVER, frame_hz=250)
    f.roll_rad, f.pitch_rad = math.radians(roll_deg), math.radians(pitch_deg)
    b.advance(300, frames=lambda k: HOVER, frame_hz=250)
    tripped = [t for t in f.texts() if "tilt" in t]
    assert (tilt > 40.0) == trips, f"the case is what its parameters say: {tilt:.1f}°"
    assert bool(tripped) == trips, (tilt, f.texts())
    if trips:
        assert tripped == [f"hexlink: tilt {round(tilt)} deg: hold 10 s"] and f.mode == BRAKE
    else:
        assert f.mode == GUIDED and not f.releases()


def test_distance_from_the_mirrored_target_takes_over_and_a_stale_target_is_not_checked():
    f = FakeArduPilot(position_ned_m=(0.3, 0.0, -2.0))
    b = Bridge(f)
    b.send_target(0.0, 0.0, -2.0)
    b.advance(300, frames=lambda k: HOVER, frame_hz=250)
    assert f.mode == GUIDED and f.passed(), "0.3 m off: inside"
    f.position_ned_m = (1.5, 1.5, -1.0)  # sqrt(1.5² + 1.5² + 1²) = 2.35 m from the target
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    assert "hexlink: 2.3 m off target: hold 10 s" in f.texts() and f.mode == BRAKE, f.texts()
    # a target from another sender, or in another frame, is not the mirrored one
    f2 = FakeArduPilot(position_ned_m=(5.0, 0.0, -2.0))
    b2 = Bridge(f2)
    b2.send_target(0.0, 0.0, -2.0, src=(255, 190))
    b2.send_target(0.0, 0.0, -2.0, frame=8)
    b2.advance(300, frames=lambda k: HOVER, frame_hz=250)
    assert f2.mode == GUIDED and f2.passed()
    # older than 1 s: not checked (the daemon stopped mirroring; its frames still pass)
    f3 = FakeArduPilot(position_ned_m=(0.0, 0.0, -2.0))
    b3 = Bridge(f3)
    b3.send_target(0.0, 0.0, -2.0)
    b3.advance(1200, frames=lambda k: HOVER, frame_hz=250)
    f3.position_ned_m = (5.0, 0.0, -2.0)
    b3.advance(300, frames=lambda k: HOVER, frame_hz=250)
    assert f3.mode == GUIDED and not any("off target" in t for t in f3.texts())


def test_out_of_range_commands_more_than_hxl_bad_n_in_a_row_take_over():
    f = FakeArduPilot()
    b = Bridge(f)
    b.advance(200, frames=lambda k: HOVER, frame_hz=250)
    high = [1.2] * 6 + [0, 0]
    for _ in range(5):  # five in a row (HXL_BAD_N): clamped and passed
        b.send(high)
        b.advance(5)
    assert f.mode == GUIDED and pwm_of(f.passed()[-6:]) == {i: 2000 for i in range(6)}
    b.send(HOVER)  # a good one resets the count
    b.advance(5)
    for _ in range(5):
        b.send(high)
        b.advance(5)
    assert f.mode == GUIDED
    b.send(high)  # the sixth in a row
    b.advance(5)
    assert f.mode == BRAKE and "hexlink: 6 bad frames: hold 10 s" in f.texts(), f.texts()


def test_no_passing_outside_the_hexlink_mode_from_the_start():
    f = FakeArduPilot(mode=LOITER)
    b = Bridge(f)
    b.advance(1000, frames=lambda k: HOVER, frame_hz=250)
    assert f.outputs() == [] and not f.named("HXL_PASS")
    f.params["HXL_MODE"] = float(LOITER)  # a vehicle flown by hexlink in another mode
    b.advance(1100, frames=lambda k: HOVER, frame_hz=250)
    assert f.passed()


def unique_controls(k: int) -> list[float]:
    """Frame k's controls: PWM 1000 + (k % 995) + i on motor i, exact in float32 after ×1000."""
    return [((k % 995) + i) / 1000.0 for i in range(6)] + [0.0, 0.0]


def test_1000_frames_per_second_drained_none_lost():
    f = FakeArduPilot()
    b = Bridge(f)
    sent_at: list[float] = []
    newest_before_run: list[int] = []
    real_run = b.run

    def run_and_check():
        newest = len(sent_at) - 1
        real_run()
        assert not f.queue, f"{len(f.queue)} frames left in the queue after a run"
        if newest >= 0:
            newest_before_run.append(newest)
            out = pwm_of(f.outputs()[-6:])
            assert out == {i: 1000 + (newest % 995) + i for i in range(6)}, (
                f"after the run the outputs are not the newest frame ({newest}): {out}"
            )

    b.run = run_and_check

    def frames(k):
        sent_at.append(f.now_ms)
        return unique_controls(k)

    b.advance(5000, frames=frames, frame_hz=1000.0, run_hz=RUN_HZ)
    b.run()  # takes what arrived after the last scheduled run
    assert len(sent_at) >= 5000 and f.dropped == 0, f"{f.dropped} of {len(sent_at)} frames lost"
    assert f.delivered == len(sent_at), f"{f.delivered} delivered of {len(sent_at)} queued"
    assert 5000 / 1000 * RUN_HZ - 2 <= b.runs <= 5000 / 1000 * RUN_HZ + 2
    fps = [c.args[1] for c in f.of("gcs:send_named_float") if c.args[0] == "HXL_FPS"]
    assert len(fps) >= 4 and all(abs(v - 1000) < 15 for v in fps[1:]), f"HXL_FPS {fps}"
    runs = [c.args[1] for c in f.of("gcs:send_named_float") if c.args[0] == "HXL_RUNS"]
    assert all(abs(v - RUN_HZ) < 5 for v in runs[1:]), f"HXL_RUNS {runs}"


def test_a_20_ms_stall_at_1000_frames_per_second_overflows_the_queue():
    """The limit the 25-frame queue sets (why the script drains every frame, every run)."""
    f = FakeArduPilot()
    b = Bridge(f)
    b.advance(200, frames=unique_controls, frame_hz=1000.0)
    assert f.dropped == 0
    b.advance(40, frames=unique_controls, frame_hz=1000.0, run_hz=1000.0 / 40)  # one run in 40 ms
    assert f.dropped > 0, "a 40 ms stall at 1 kHz should overflow 25 frames"


def test_disabled_does_nothing():
    f = FakeArduPilot()
    f.params["HXL_ENABLE"] = 0.0
    b = Bridge(f)
    b.advance(3000, frames=lambda k: HOVER, frame_hz=250)
    b.advance(1000)
    names = {c.name for c in f.calls}
    assert f.outputs() == [] and not f.of("arming:disarm") and not f.of("vehicle:set_mode")
    assert not f.of("gcs:send_named_float")
    assert [t for t in f.texts() if t != "hexlink: bridge loaded"] == []
    assert names <= {
        "millis",
        "uint32_t_ud:toint",
        "mavlink:init",
        "mavlink:register_rx_msgid",
        "mavlink:receive_chan",
        "param:add_table",
        "param:add_param",
        "param:get",
        "SRV_Channels:find_channel",
        "gcs:send_text",
    }, names
    assert b.delay_ms >= 50, "disabled, it need not run every millisecond"
    # enabled again (parameters re-read within a second): passes, nothing stale first
    f.params["HXL_ENABLE"] = 1.0
    b.advance(1100, frames=lambda k: HOVER, frame_hz=250)
    assert pwm_of(f.outputs()) == {i: 1500 for i in range(6)}


@pytest.mark.parametrize(
    "change, problem",
    [
        ({"functions": {33: 0, 34: 1, 35: 2, 36: 3, 37: 4}}, "hexlink: not passing: no output is Motor6 (38)"),
        (
            {"params": {"MAV_SYSID": 1.0, "MOT_PWM_MIN": 0.0, "MOT_PWM_MAX": 0.0}},
            "hexlink: not passing: MOT_PWM_MIN/MAX 0/0 bad",
        ),
    ],
)
def test_unusable_outputs_refuse_to_pass_and_say_why(change, problem):
    f = FakeArduPilot(**change)
    b = Bridge(f)
    b.advance(2000, frames=lambda k: HOVER, frame_hz=250)
    assert f.outputs() == [] and f.texts().count(problem) == 1, f.texts()


def test_a_binding_outside_the_docs_fails_the_test():
    """The fake is strict: an undocumented binding, '.' for ':', a float PWM all fail."""
    for bad, why in [
        ("SRV_Channels:set_output_pwm(33, 1500)", "SRV_Channels:set_output_pwm"),
        ("SRV_Channels.find_channel(33)", "'.' instead of ':'"),
        ("SRV_Channels:set_output_pwm_chan_timeout(0, 1500.5, 100)", "pwm must be integer"),
        ("os.exit()", "global os"),
    ]:
        src = SCRIPT.read_text().replace('text(MAV_SEVERITY_INFO, "bridge loaded")', bad)
        with pytest.raises(AssertionError, match=re.escape(why)):
            Bridge(source=src)


def test_sitl_parameter_file_sets_what_the_chain_needs_and_says_why():
    path = ROOT / "fc" / "ardupilot" / "hexlink-sitl.parm"
    lines = path.read_text().splitlines()
    values: dict[str, float] = {}
    for i, line in enumerate(lines):
        if not line.strip() or line.startswith("#"):
            continue
        name, value = line.split()
        values[name] = float(value)
        j = i - 1
        while j >= 0 and lines[j].strip() and not lines[j].startswith("#"):
            j -= 1  # a group of related lines shares one comment
        assert j >= 0 and lines[j].startswith("#"), f"{name}: no comment says why"
    assert {f"SERVO{i}_FUNCTION": 32.0 + i for i in range(1, 7)}.items() <= values.items()
    assert values["SCR_ENABLE"] == 1 and values["FRAME_CLASS"] == 2 and values["DISARM_DELAY"] == 0
    assert (values["MOT_PWM_MIN"], values["MOT_PWM_MAX"]) == (1000, 2000)
    # the bridge's parameters: listed (commented: defaults files do not reach them) with the
    # script's own defaults
    b = Bridge()
    listed = dict(re.findall(r"^#(HXL_\w+) (\S+)$", path.read_text(), flags=re.MULTILINE))
    assert {k: float(v) for k, v in listed.items()} == {k: v for k, v in b.fake.params.items() if k.startswith("HXL_")}


def test_no_integer_constant_beyond_32_bits_but_the_elapsed_mask():
    """ArduPilot's Lua integers are 32-bit: a literal ≥ 0x80000000 is negative there (lupa's Lua
    5.4 here is 64-bit and would not show it). The one allowed is ``& 0xFFFFFFFF`` in elapsed_ms,
    which is the identity there and the wrap here; any compare against such a constant would
    never come true on the vehicle (found in SITL: the hold's LAND never came)."""
    code = strip_lua(SCRIPT.read_text())
    big = [
        (m.group(0), code[max(0, m.start() - 30) : m.end()])
        for m in re.finditer(r"\b0[xX][0-9A-Fa-f]+\b|\b\d{10,}\b", code)
        if int(m.group(0), 0) > 0x7FFFFFFF
    ]
    assert [b for b, ctx in big if "(now - since) &" not in ctx] == [], big
    assert len(big) == 1, f"the elapsed mask is there: {big}"


def test_while_passing_the_throttle_over_hover_goes_to_the_daemon_at_10_hz():
    """HXL_THX = ArduPilot's own throttle (motors:get_throttle, reaching no motor while hexlink
    flies) − MOT_THST_HOVER, every 100 ms while passing and never otherwise: the daemon moves its
    mirrored target until that is ~0, so a take-over starts from a hover's throttle (issue 20)."""
    f = FakeArduPilot(params={"MAV_SYSID": 1.0, "MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0, "MOT_THST_HOVER": 0.27})
    f.armed, f.throttle = False, 0.75
    b = Bridge(f)
    b.advance(1000, frames=lambda k: HOVER, frame_hz=250)
    assert not f.named("HXL_THX"), "not while disarmed (not passing)"
    f.armed = True
    b.advance(2000, frames=lambda k: HOVER, frame_hz=250)
    thx = f.named("HXL_THX")
    assert 19 <= len(thx) <= 21, f"10 Hz over 2 s: {len(thx)}"
    assert all(abs(c.args[1] - 0.48) < 1e-6 for c in thx), [c.args[1] for c in thx]
    gaps = [b_.t_ms - a.t_ms for a, b_ in zip(thx, thx[1:])]
    assert min(gaps) >= 100 and max(gaps) <= 110, gaps
    f.throttle = 0.20
    b.advance(300, frames=lambda k: HOVER, frame_hz=250)
    assert abs(f.named("HXL_THX")[-1].args[1] + 0.07) < 1e-6, "follows the throttle, negative below hover"
    f.mode = LOITER  # the pilot takes over: ArduPilot flies, no more HXL_THX
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    n = len(f.named("HXL_THX"))
    b.advance(1000, frames=lambda k: HOVER, frame_hz=250)
    assert len(f.named("HXL_THX")) == n, "none while ArduPilot flies"


def test_without_mot_thst_hover_there_is_no_throttle_report():
    f = FakeArduPilot()  # no MOT_THST_HOVER (param:get returns nil)
    b = Bridge(f)
    b.advance(1000, frames=lambda k: HOVER, frame_hz=250)
    assert f.passed() and not f.named("HXL_THX")


def test_on_the_6dof_frame_arduPilots_attitude_target_follows_the_vehicle_while_passing():
    """In a tilted hover ArduPilot's own controller (running, reaching no motor while hexlink
    flies) saw the tilt as an attitude error and wound up its rate integrators; a take-over then
    swung the vehicle to 30° (ArduCopter SITL, issue 20). On FRAME_CLASS 16 the bridge keeps the
    attitude target offset at the vehicle's roll and pitch, low-passed over 0.5 s, while it
    passes, and sets it back to level at the take-over."""
    params = {"MAV_SYSID": 1.0, "MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0, "FRAME_CLASS": 16.0}
    f = FakeArduPilot(params=params)
    f.roll_rad, f.pitch_rad = math.radians(10.0), math.radians(-4.0)
    f.armed = False
    b = Bridge(f)
    b.advance(500, frames=lambda k: HOVER, frame_hz=250)
    assert not f.offsets, "not while it does not pass"
    f.armed = True
    b.advance(500, frames=lambda k: HOVER, frame_hz=250)
    assert f.passed() and len(f.offsets) > 50, len(f.offsets)
    # a first-order lag of 0.5 s: 1 − e^−1 = 63 % of the tilt after 0.5 s, all of it after a few
    r, p = f.offsets[-1]
    assert 0.57 * 10.0 < r < 0.69 * 10.0 and 0.57 * 4.0 < -p < 0.69 * 4.0, f.offsets[-1]
    b.advance(2500, frames=lambda k: HOVER, frame_hz=250)
    assert abs(f.offsets[-1][0] - 10.0) < 0.05 * 10.0 and abs(f.offsets[-1][1] + 4.0) < 0.05 * 4.0, f.offsets[-1]
    settled = f.offsets[-1][0]
    f.roll_rad = math.radians(20.0)  # a fault's fast swing: 40 ms, then back
    b.advance(40, frames=lambda k: HOVER, frame_hz=250)
    f.roll_rad = math.radians(10.0)
    assert f.offsets[-1][0] - settled < 1.0, "a fast swing does not carry the target along"
    f.mode = BRAKE  # the pilot's switch: ArduPilot flies, level again
    b.advance(100, frames=lambda k: HOVER, frame_hz=250)
    n = len(f.offsets)
    assert f.offsets[-1] == (0.0, 0.0), f.offsets[-3:]
    b.advance(500, frames=lambda k: HOVER, frame_hz=250)
    assert len(f.offsets) == n, "left alone while ArduPilot flies"
    f.mode = GUIDED  # hand-back: from level again
    b.advance(20, frames=lambda k: HOVER, frame_hz=250)
    assert len(f.offsets) > n and f.offsets[n][0] == 0.0 and f.offsets[-1][0] < 1.0, f.offsets[n:]


def test_on_other_frames_the_attitude_target_is_left_alone():
    """attitude_control is the 6DoF frame's (AC_AttitudeControl_Multi_6DoF): not touched on the
    plain hexa mixer (FRAME_CLASS 2) the fallback-free set-up flies."""
    params = {"MAV_SYSID": 1.0, "MOT_PWM_MIN": 1000.0, "MOT_PWM_MAX": 2000.0, "FRAME_CLASS": 2.0}
    f = FakeArduPilot(params=params)
    f.roll_rad = math.radians(10.0)
    b = Bridge(f)
    b.advance(1000, frames=lambda k: HOVER, frame_hz=250)
    f.mode = BRAKE
    b.advance(200, frames=lambda k: HOVER, frame_hz=250)
    assert f.passed() and not f.offsets
