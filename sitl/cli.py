"""``hexlink-sitl``: the bundled simulator as a process.

    hexlink-sitl --config FILE [--listen URL] [--lockstep] [--scenario FILE] [--log FILE] [--duration S]
    hexlink-sitl --config FILE --ardupilot-json [udpin:HOST:PORT] [--scenario FILE] [--log FILE] [--duration S]
    hexlink-sitl --config FILE --px4 [tcp:HOST:PORT] [--scenario FILE] [--log FILE] [--duration S]

``--listen`` overrides ``sim.listen_url`` (default udpin:127.0.0.1:14560); ``--lockstep``
turns lockstep on (``sim.lockstep`` otherwise); ``--scenario`` replaces ``[sim.scenario]``;
``--log`` writes the true-state CSV (one row per feedback period); ``--duration`` stops after
that much simulated time. ``--ardupilot-json`` serves ArduPilot SITL's JSON physics interface
instead of the MAVLink face (``sitl.ardupilot_json``; default ``sim.ardupilot_json.listen_url``,
udpin:127.0.0.1:9002; always lockstep with ArduPilot's servo packets; ``--log`` one row per frame).
``--px4`` is PX4 SITL's physics (``sitl.px4_face``: simulator_mavlink over TCP, PX4 connects;
default tcp:127.0.0.1:4560; lockstep, one period per HIL_ACTUATOR_CONTROLS).

Exit codes: 0 done or stopped by SIGINT/SIGTERM, 2 bad usage or configuration (one line on
stderr: ``FILE: FIELD: problem``), 1 runtime failure (e.g. the port is taken).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from hexlink.errors import ConfigError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hexlink-sitl", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="deployment TOML ([vehicle] and [sim] are read)")
    p.add_argument("--listen", help="udpin:HOST:PORT (or udpout:HOST:PORT); default sim.listen_url")
    p.add_argument("--lockstep", action="store_true", help="advance one feedback period per actuator command")
    p.add_argument("--scenario", help="scenario TOML replacing [sim.scenario]")
    p.add_argument("--log", help="CSV of the true state, one row per feedback period")
    p.add_argument("--duration", type=float, help="stop after this much simulated time, s")
    p.add_argument(
        "--ardupilot-json",
        nargs="?",
        const="",
        default=None,
        metavar="URL",
        help="be ArduPilot SITL's physics (JSON interface) on udpin:HOST:PORT; default sim.ardupilot_json.listen_url",
    )
    p.add_argument(
        "--px4",
        nargs="?",
        const="tcp:127.0.0.1:4560",
        default=None,
        metavar="URL",
        help="be PX4 SITL's physics (simulator_mavlink) listening on tcp:HOST:PORT; default tcp:127.0.0.1:4560",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C before the signal handlers were installed
        return EXIT_OK


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from hexlink.config import load_config, load_scenario, parse_udp_url
    from hexlink.service.logs import flush_suppressed, setup_logging
    from sitl.server import SimServer

    if args.listen:
        try:
            parse_udp_url(args.listen)
        except ValueError as exc:
            parser.error(f"--listen: {exc}")
    if args.ardupilot_json:
        try:
            if parse_udp_url(args.ardupilot_json)[0] != "udpin":
                parser.error("--ardupilot-json: give udpin:HOST:PORT (ArduPilot sends first)")
        except ValueError as exc:
            parser.error(f"--ardupilot-json: {exc}")
    if args.ardupilot_json is not None and (args.listen or args.lockstep):
        parser.error("--ardupilot-json replaces the MAVLink face: no --listen / --lockstep with it")
    if args.px4 is not None:
        from sitl.px4_face import parse_tcp_url

        try:
            px4_host, px4_port = parse_tcp_url(args.px4)
        except ValueError as exc:
            parser.error(f"--px4: {exc}")
        if args.listen or args.lockstep or args.ardupilot_json is not None:
            parser.error("--px4 replaces the MAVLink face: no --listen / --lockstep / --ardupilot-json with it")
    if args.duration is not None and not (0 < args.duration < float("inf")):
        parser.error("--duration must be a positive number of seconds")
    try:
        cfg = load_config(args.config)
        scenario = load_scenario(args.scenario) if args.scenario else None
        if args.px4 is not None:
            from sitl.px4_face import Px4Face

            server = Px4Face(cfg, px4_host, px4_port, scenario=scenario, log_path=args.log, source=args.config)
        elif args.ardupilot_json is not None:
            from sitl.ardupilot_json import ArduPilotJsonServer, ArduPilotJsonSim

            sim = ArduPilotJsonSim(cfg, scenario, source=args.config)
            server = ArduPilotJsonServer(sim, args.ardupilot_json or None, log_path=args.log)
        else:
            server = SimServer(
                cfg,
                listen_url=args.listen,
                lockstep=True if args.lockstep else None,
                log_path=args.log,
                scenario=scenario,
                source=args.config,
            )
    except ConfigError as exc:
        print(f"hexlink-sitl: {exc}", file=sys.stderr)
        return EXIT_CONFIG

    setup_logging(cfg.logging.format, cfg.logging.level, cfg.logging.repeat_interval_s)
    stop = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        with server:
            server.run(stop, duration_s=args.duration)
    except OSError as exc:
        print(f"hexlink-sitl: {server.listen_url}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        flush_suppressed()
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
