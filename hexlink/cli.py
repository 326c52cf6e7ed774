"""``hexlink`` command line: check, inspect, run, demo, campaign, plot, config-doc, init, export.

Exit codes: 0 success, 1 runtime failure, 2 bad usage or bad configuration (one line on
stderr naming the file, the field and what is wrong).
"""

from __future__ import annotations

import argparse
import sys

from hexlink import __version__
from hexlink.errors import HexlinkError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2


def _cmd_check(args: argparse.Namespace) -> int:
    from hexlink.config import load_config
    from hexlink.config.build import decoupler

    cfg = load_config(args.file)
    decoupler(cfg, args.file)
    from hexlink.link.signing import key_from_config

    key_from_config(cfg.signing, args.file)  # the key file must exist, be owner-only and well formed
    print(f"{args.file}: ok")
    return EXIT_OK


def _config_error(path: str, exc: HexlinkError) -> HexlinkError:
    from hexlink.config.build import as_config_error

    return as_config_error(exc, path)


def _need(module: str, extra: str, what: str) -> None:
    """Exit 2 with one line naming the extra when an optional dependency is missing."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise MissingExtra(
            f"{what} needs the '{extra}' extra: pip install 'hexlink[{extra}]' ({module} is not installed)"
        )


class MissingExtra(HexlinkError):
    """An optional dependency is not installed (exit 2, one line)."""


def _cmd_inspect(args: argparse.Namespace) -> int:
    from hexlink.config import load_config
    from hexlink.tools.report import run_inspect

    cfg = load_config(args.file)
    try:
        return run_inspect(cfg, as_json=args.json, out=sys.stdout)
    except HexlinkError as exc:
        raise _config_error(args.file, exc) from None


def _cmd_run(args: argparse.Namespace) -> int:
    from hexlink.config.link_url import check_link_urls
    from hexlink.service.daemon import run_from_args
    from hexlink.tools.px4_readback import preflight

    check_link_urls({"--vehicle": args.vehicle, "--gcs": args.gcs})  # exit 2, one line, before the config

    return run_from_args(args, preflight=preflight)  # [px4] param_check_url: PX4's parameters read back


def _cmd_demo(args: argparse.Namespace) -> int:
    _need("matplotlib", "sim", "hexlink demo")
    _need("tomli_w", "sim", "hexlink demo")
    if args.config is None:  # the bundled patent-hex airframe (the checkout's file in a checkout)
        from hexlink.tools.bundled import airframe

        args.config = str(airframe("patent-hex"))
    from sitl.demo import run_demo

    return run_demo(args)


def _cmd_campaign(args: argparse.Namespace) -> int:
    _need("matplotlib", "campaign", "hexlink campaign")  # its plots; Dask and tqdm are asked for where used
    from sitl.campaign.cli import main as campaign_main  # sitl only inside the handler

    return campaign_main(args)


def _cmd_plot(args: argparse.Namespace) -> int:
    _need("matplotlib", "plots", "hexlink plot")
    from hexlink.tools.plot import run_plot

    return run_plot(args)


def _cmd_health(args: argparse.Namespace) -> int:
    from hexlink.service.health import run_health

    return run_health(args)


def _cmd_config_doc(args: argparse.Namespace) -> int:
    from hexlink.config.reference import render_markdown

    sys.stdout.write(render_markdown())
    return EXIT_OK


def _cmd_export_ardupilot_frame(args: argparse.Namespace) -> int:
    from hexlink.tools.ardupilot_frame import run_export

    return run_export(args)


def _cmd_export_px4_params(args: argparse.Namespace) -> int:
    from hexlink.tools.px4_params import run_export

    return run_export(args)


def _cmd_px4_check(args: argparse.Namespace) -> int:
    from hexlink.tools.px4_readback import run_check

    return run_check(args)


def _cmd_export_bundled(args: argparse.Namespace) -> int:
    from hexlink.tools.bundled import run_export

    return run_export(args)


def _cmd_init(args: argparse.Namespace) -> int:
    from hexlink.tools.bundled import run_init

    return run_init(args)


def _campaign_arguments(p: argparse.ArgumentParser) -> None:
    """``hexlink campaign`` options (kept here so ``hexlink --help`` never imports sitl)."""
    p.add_argument("spec", help="campaign spec (TOML; see docs/campaigns.md)")
    p.add_argument("--out", default=None, help="output directory (default: campaign-<spec name>); rerun to resume")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPUs; 1 = serial)")
    g.add_argument("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://HOST:8786")
    p.add_argument(
        "--replay", type=int, default=None, metavar="SEED", help="fly the run with this seed, with plots and logs"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hexlink", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("check", help="validate a config file (exit 0 good, 2 bad)")
    s.add_argument("file")
    s.set_defaults(func=_cmd_check)

    s = sub.add_parser("inspect", help="frame report: B, M_rel, M_co, Map, ξ̂, hover, margins")
    s.add_argument("file")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=_cmd_inspect)

    s = sub.add_parser("run", help="the companion-computer daemon")
    s.add_argument("--config", required=True)
    s.add_argument(
        "--vehicle",
        help="vehicle link URL: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
        "/dev/ttyX,BAUD or serial:/dev/ttyX:BAUD",
    )
    s.add_argument("--gcs", help="ground-station link URL (the same forms as --vehicle)")
    s.add_argument("--log-format", choices=["text", "json"], help="override logging.format")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("demo", help="fly a scripted mission on the bundled simulator")
    s.add_argument("--config", default=None, help="airframe (default: the bundled patent-hex config)")
    s.add_argument("--out", default="demo-out", help="directory for plots and logs")
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser("campaign", help="Monte Carlo campaign: many simulated flights over sampled uncertainties")
    _campaign_arguments(s)
    s.set_defaults(func=_cmd_campaign)

    s = sub.add_parser("plot", help="PNG plots from a .tlog or a per-tick log")
    s.add_argument("log")
    s.add_argument("--out", required=True)
    s.set_defaults(func=_cmd_plot)

    s = sub.add_parser(
        "health", help="exit 0 if the control loop touched its heartbeat file recently (Docker HEALTHCHECK)"
    )
    from hexlink.service.health import add_arguments

    add_arguments(s)
    s.set_defaults(func=_cmd_health)

    s = sub.add_parser("config-doc", help="print the config reference (Markdown) from the models")
    s.set_defaults(func=_cmd_config_doc)

    s = sub.add_parser("init", help="write a starting config for a bundled airframe (validated)")
    s.add_argument("--airframe", required=True, help="bundled airframe: patent-hex, tilted-hex, uneven-hex")
    s.add_argument("--out", default="hexlink.toml", help="config file to write (default: ./hexlink.toml)")
    s.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    s.set_defaults(func=_cmd_init)

    s = sub.add_parser("export", help="write files for other systems: from a config, or the bundled ones")
    exp = s.add_subparsers(dest="export_kind", required=True)
    for kind, what in (
        ("ardupilot-bridge", "the ArduPilot Lua bridge (hexlink.lua) and its parameter file, for the SD card"),
        ("systemd", "the systemd unit (hexlink.service) and the serial-link drop-in (hexlink-serial.conf)"),
        ("examples", "the campaign examples (DIR/examples) and the airframes they name (DIR/config)"),
    ):
        e = exp.add_parser(kind, help=what)
        e.add_argument("dir", metavar="DIR", help="directory to write into (created if missing)")
        e.add_argument("--force", action="store_true", help="overwrite files that exist")
        e.set_defaults(func=_cmd_export_bundled)
    e = exp.add_parser(
        "ardupilot-frame", help="ArduPilot 6DoF scripting frame (FRAME_CLASS 16) Lua script from [vehicle]"
    )
    e.add_argument("--config", required=True, help="deployment TOML ([vehicle] is read)")
    e.add_argument("--out", help="write the Lua script here (default: standard output)")
    e.add_argument(
        "--lateral-thrust",
        action="store_true",
        help="let ArduPilot move sideways with forward/right thrust instead of tilting",
    )
    e.set_defaults(func=_cmd_export_ardupilot_frame)
    e = exp.add_parser("px4-params", help="PX4 control-allocator (CA_ROTORn_*) and failsafe parameters from [vehicle]")
    e.add_argument("--config", required=True, help="deployment TOML ([vehicle] is read)")
    e.add_argument("--out", help="write the parameters here (default: standard output)")
    e.add_argument(
        "--format",
        choices=["params", "shell", "env"],
        default="params",
        help="params: QGroundControl parameter file; shell: `param set` lines; env: PX4_PARAM_* for SITL",
    )
    e.add_argument("--system-id", type=int, default=1, help="vehicle id in the params file (PX4's MAV_SYS_ID)")
    e.add_argument("--no-failsafe", action="store_true", help="only the airframe, not COM_OF_LOSS_T / COM_OBL_RC_ACT")
    e.set_defaults(func=_cmd_export_px4_params)
    s = sub.add_parser(
        "px4-check",
        help="read PX4's parameters back over MAVLink and compare them with `export px4-params` (exit 0 equal, 1 not)",
    )
    s.add_argument("--config", required=True, help="deployment TOML ([vehicle], [px4] target_system_id)")
    s.add_argument(
        "--url", required=True, help="MAVLink UDP link to PX4, e.g. udpin:127.0.0.1:14540 (its offboard link)"
    )
    s.add_argument("--target-system", type=int, help="PX4's MAV_SYS_ID (default: [px4] target_system_id)")
    s.add_argument("--timeout", type=float, default=20.0, help="seconds to wait for the answers (default 20)")
    s.add_argument("--no-failsafe", action="store_true", help="only the airframe, as `export px4-params --no-failsafe`")
    s.add_argument(
        "--encoding", choices=["bytewise", "cast"], default="bytewise", help="integer encoding (PX4: bytewise)"
    )
    s.set_defaults(func=_cmd_px4_check)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except HexlinkError as exc:
        print(f"hexlink: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
