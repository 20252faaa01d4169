"""`ductbot`: the command line.

    ductbot serve      the operator console in the browser (embedded simulated robot)
    ductbot headless   the control loop without a browser: metrics, figures, logs
    ductbot robot      serve the robot side of the Zenoh wire (--sim: the simulated plant)
    ductbot bench      performance figures, each against a bare baseline measured in the same run
    ductbot describe   the robot model and a duct layout, as ductbot reads them

Exit codes: 0 success, 1 a run failed (e.g. diverged), 2 bad input or not available.
"""

from __future__ import annotations

import argparse
import sys

NOT_YET = {  # sub-command: (issue, what it brings)
    "headless": ("#3", "the RBF adaptive robust controller and the headless mode"),
    "robot": ("#6", "the Zenoh bridge"),
}


def _add_serve(sub) -> None:
    p = sub.add_parser(
        "serve",
        help="start the operator console (simulated robot, in-process)",
        description="Start the operator console. Binds 127.0.0.1 unless --host says otherwise.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 = any free)")
    p.add_argument("--layout", default=None, help="duct layout JSON (default: packaged layout)")


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="measure performance figures against bare baselines")
    p.add_argument("--quick", action="store_true", help="short run (under 2 minutes)")
    p.add_argument("--json", dest="json_path", default=None, help="also write the figures here")


def _add_describe(sub) -> None:
    p = sub.add_parser("describe", help="print the robot model and a duct layout")
    p.add_argument("--layout", default=None, help="duct layout JSON to check and describe")
    p.add_argument("--urdf-path", action="store_true", help="print the packaged URDF's path only")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ductbot",
        description="Operator console and adaptive robust RBF controller for a duct cleaning "
        "robot.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_serve(sub)
    for name, what in (
        ("headless", "run the control loop without a browser"),
        ("robot", "serve the robot side of the Zenoh wire"),
    ):
        sub.add_parser(name, help=f"{what} (arrives with issue {NOT_YET[name][0]})")
    _add_bench(sub)
    _add_describe(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args, unknown = build_parser().parse_known_args(argv)
    if unknown and args.command not in NOT_YET:
        build_parser().parse_args(argv)  # reports the unknown arguments and exits 2
    if args.command in NOT_YET:
        issue, what = NOT_YET[args.command]
        print(
            f"ductbot {args.command} is not available yet: it arrives with issue {issue} ({what}).",
            file=sys.stderr,
        )
        return 2
    if args.command == "serve":
        from app.console import serve

        return serve(host=args.host, port=args.port, layout_path=args.layout)
    if args.command == "bench":
        from app.bench import run_bench

        return run_bench(quick=args.quick, json_path=args.json_path)
    if args.command == "describe":
        from app.describe import describe

        return describe(layout_path=args.layout, urdf_path_only=args.urdf_path)
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.exit(main())
