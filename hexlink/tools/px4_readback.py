"""Read PX4's parameters back over MAVLink and compare them with what hexlink exports (issue 20 §3).

PX4's offboard-loss failsafe and its own control allocator fly the vehicle when hexlink stops,
and both depend on parameters (:func:`hexlink.tools.px4_params.export_params`). Writing them is
not enough: a value set equal to PX4's compiled default is stored as "default", so a later
``param set-default`` in PX4's start-up scripts silently replaces it (seen with
``EKF2_GPS_DELAY``: 110 set, 10 read back). So before hexlink flies on PX4 it asks PX4 for every
exported parameter (PARAM_REQUEST_READ by name) and refuses on any difference.

- :class:`Readback` is the protocol without I/O: :meth:`Readback.requests` gives the requests due
  now (each unanswered name again every ``retry_s``), :meth:`Readback.feed` takes PX4's
  PARAM_VALUE answers, :meth:`Readback.mismatches` says what differs or never answered.
- :func:`read_back` runs it over a UDP link: ``udpin:127.0.0.1:14540`` is where PX4's offboard
  (onboard-mode) link sends, the port MAVSDK listens on; the requests go back to where PX4's
  datagrams come from, so the first ones wait for PX4's first heartbeat (≤ 1 s).
- ``hexlink px4-check --config F --url U`` (exit 0 all equal, 1 a difference or no answer, 2 a
  bad config), and ``[px4] param_check_url`` makes ``hexlink run`` do the same before it opens
  its links: it refuses to start, one line per difference, exit 2.

Values: PX4 sends integer parameters byte-wise in PARAM_VALUE's float field (its
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ``encoding="cast"`` reads them as plain floats
(ArduPilot's way). Reals are compared after rounding the exported value to float32, with a
relative tolerance of 1e-6 (PX4 stores float32).
"""

from __future__ import annotations

import argparse
import logging
import math
import struct
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from hexlink.tools.px4_params import Param, export_params

log = logging.getLogger("hexlink.px4")

#: MAV_PARAM_TYPE → struct format of the integer types (UINT8 .. INT32); 9 is REAL32
INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
PARAM_REAL32 = 9
ENCODINGS = ("bytewise", "cast")
REL_TOL = 1e-6


def decode_value(value: float, param_type: int, encoding: str = "bytewise") -> float | int:
    """PARAM_VALUE's ``param_value`` as the parameter's own value."""
    if param_type in INT_FORMATS:
        if encoding == "cast":
            return int(value)
        raw = struct.pack("<f", value)  # the four bytes PX4 copied the integer into
        fmt = INT_FORMATS[param_type]
        return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]
    return float(value)


def equal(expected: Param, got: float | int) -> bool:
    """True when PX4's value is the exported one (ints exactly, reals to float32 and ``REL_TOL``)."""
    if expected.is_int:
        return isinstance(got, int) and got == expected.value
    want = struct.unpack("<f", struct.pack("<f", float(expected.value)))[0]
    return math.isfinite(got) and abs(got - want) <= REL_TOL * max(1.0, abs(want))


@dataclass(frozen=True)
class Mismatch:
    name: str
    expected: float | int
    got: float | int | None  # None: PX4 never answered for this name

    def text(self) -> str:
        if self.got is None:
            return f"{self.name}: no answer from PX4 (not a parameter of this PX4, or the link is down)"
        return f"{self.name} is {self.got:g} on PX4, exported {self.expected:g}"


class Readback:
    """Ask for each parameter by name until it answers; compare. No I/O, no clock of its own."""

    def __init__(
        self,
        params: Iterable[Param],
        *,
        target_system: int,
        target_component: int = 1,
        encoding: str = "bytewise",
        retry_s: float = 0.5,
    ):
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
        self.params = {p.name: p for p in params}
        self.target = (target_system, target_component)
        self.encoding = encoding
        self.retry_s = retry_s
        self.got: dict[str, float | int] = {}
        self._asked: dict[str, float] = {}

    @property
    def done(self) -> bool:
        return len(self.got) == len(self.params)

    def requests(self, now_s: float, mav) -> list:
        """PARAM_REQUEST_READ messages due at ``now_s`` (built with ``mav``, a pymavlink MAVLink)."""
        out = []
        for name in self.params:
            if name in self.got or now_s - self._asked.get(name, -math.inf) < self.retry_s:
                continue
            self._asked[name] = now_s
            out.append(mav.param_request_read_encode(*self.target, name.encode(), -1))
        return out

    def feed(self, msg) -> None:
        """Take one message; PARAM_VALUEs of asked-for names from the target system count."""
        if msg.get_type() != "PARAM_VALUE" or msg.get_srcSystem() != self.target[0]:
            return
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
        if name in self.params:
            self.got[name] = decode_value(msg.param_value, msg.param_type, self.encoding)

    def mismatches(self) -> list[Mismatch]:
        out = []
        for name, p in self.params.items():
            got = self.got.get(name)
            if got is None or not equal(p, got):
                out.append(Mismatch(name, p.value, got))
        return out


def read_back(
    url: str,
    params: Iterable[Param],
    *,
    target_system: int,
    timeout_s: float = 20.0,
    encoding: str = "bytewise",
    own_system: int = 255,
    clock: Callable[[], float] = time.monotonic,
) -> list[Mismatch]:
    """Run a :class:`Readback` over the UDP link ``url`` until all answered or ``timeout_s``."""
    import select

    from hexlink.link.codec import Codec
    from hexlink.service.links import open_link

    rb = Readback(params, target_system=target_system, encoding=encoding)
    codec = Codec(own_system, 191)  # the requester: hexlink's component id
    deadline = clock() + timeout_s
    with open_link(url, name="px4-params") as link:
        while not rb.done and (now := clock()) < deadline:
            for m in rb.requests(now, codec.mav):
                link.send(m.pack(codec.mav))
            fds = link.filenos()
            if fds:
                select.select(fds, [], [], min(0.05, max(0.0, deadline - now)))
            for data, _addr in link.receive():
                for msg in codec.decode(data):
                    rb.feed(msg)
    return rb.mismatches()


def expected_params(cfg, *, failsafe: bool = True) -> list[Param]:
    """What PX4 must hold for ``cfg``: the export, failsafe included unless ``failsafe`` is False."""
    return export_params(cfg, failsafe=failsafe)


def preflight(cfg) -> list[str]:
    """``hexlink run``'s check (``[px4] param_check_url``): the problems, one line each; [] = fly.

    Nothing to check (``[]``) unless the vehicle is PX4 over DDS and a check URL is set."""
    if cfg.link.vehicle != "px4-dds" or not cfg.px4.param_check_url:
        return []
    params = expected_params(cfg, failsafe=cfg.px4.param_check_failsafe)
    url = cfg.px4.param_check_url
    log.info("reading %d parameters back from PX4 over %s", len(params), url)
    bad = read_back(
        url,
        params,
        target_system=cfg.px4.target_system_id,
        timeout_s=cfg.px4.param_check_timeout_s,
        own_system=cfg.link.system_id,
    )
    if not bad:
        log.info("PX4 holds all %d exported parameters", len(params))
        return []
    return [f"px4.param_check_url: {m.text()}" for m in bad] + [
        f"px4.param_check_url: {len(bad)} of {len(params)} exported parameters differ on PX4 (hexlink export "
        "px4-params): refusing to fly"
    ]


def run_check(args: argparse.Namespace) -> int:
    """CLI ``hexlink px4-check``: 0 all equal, 1 a difference or no answer (listed); bad config raises."""
    from hexlink.config import load_config

    cfg = load_config(args.config)
    params = expected_params(cfg, failsafe=not args.no_failsafe)
    bad = read_back(
        args.url,
        params,
        target_system=args.target_system or cfg.px4.target_system_id,
        timeout_s=args.timeout,
        encoding=args.encoding,
    )
    for m in bad:
        print(f"hexlink px4-check: {m.text()}", file=sys.stderr)
    if bad:
        print(f"hexlink px4-check: {len(bad)} of {len(params)} parameters differ: do not fly", file=sys.stderr)
        return 1
    print(f"hexlink px4-check: all {len(params)} exported parameters read back equal")
    return 0
