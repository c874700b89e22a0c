"""`odin calibrate RUN`: pick the surface markings of a run -> [camera] points of its experiment.toml."""

from __future__ import annotations

import argparse
import sys

from odin_id.cli._args import whole

_EPILOG = """\
examples:
  odin calibrate runs/r01                      pick the points on a local web page, Save writes them
  odin calibrate runs/r01 --lanes 6 --no-browser --port 8765
  odin calibrate runs/r01 --points points.csv  no page: the points of a CSV (u_px, v_px, x_m, y_m)

Only [camera] points of experiment.toml changes (its comments and other keys stay); the old file is
copied to RUN/derived/experiment.toml.bak first. See docs/calibrate.md."""


def register(sub):
    p = sub.add_parser(
        "calibrate",
        help="pick the surface markings of a run's video (-> [camera] points of experiment.toml)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EPILOG,
        description="Show the run's pool without the vehicle (the median of frames sampled across the "
        "video) on a local web page; click the markings on the water surface (a click snaps to the "
        "nearest detected blob, corner or line end), give their pool coordinates (typed, or from a "
        "template of corners, lane-line ends and T-marks), and watch each point's residual in pixels and "
        "in centimetres on the surface, and its leave-one-out error. Save writes [camera] points of "
        "experiment.toml. With --points, the same from a CSV file without a browser.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder (experiment.toml, video, ...)")
    p.add_argument(
        "--points",
        metavar="points.csv",
        default=None,
        help="no page: read the points (columns u_px, v_px, x_m, y_m), print the residuals, save them",
    )
    p.add_argument(
        "--port",
        type=whole(0, 65535),
        default=0,
        metavar="N",
        help="port of the page on 127.0.0.1 (default: a free one)",
    )
    p.add_argument(
        "--no-browser", action="store_true", help="print the page's address, do not open a browser"
    )
    p.add_argument(
        "--lanes",
        type=whole(1, 20),
        default=8,
        metavar="N",
        help="lanes of the pool template (default 8; the page can change it)",
    )
    p.set_defaults(func=run)


def run(args):
    if args.lanes < 1:
        raise ValueError(f"--lanes must be at least 1, got {args.lanes}")
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port must be 0..65535, got {args.port}")
    if args.points:
        return _from_csv(args)
    return _serve(args)


def _from_csv(args):
    from odin_id.stages.calibrate import (
        evaluate_points,
        read_calibration_run,
        read_points_csv,
        save_camera_points,
    )

    run = read_calibration_run(args.run_dir)
    pixels, pool_xy = read_points_csv(args.points)
    table = evaluate_points(pixels, pool_xy, run.matrix, run.distortion)
    print(table.format())
    if not table.fitted:
        raise ValueError(f"{args.points}: not saved: {table.message}")
    path, backup = save_camera_points(args.run_dir, pixels, pool_xy)
    print(f"written {len(pixels)} points to {path} (the old file is in {backup})")
    return 0


def _serve(args):
    import webbrowser

    from odin_id.stages.calibrate_page import CalibrationPage, make_server

    page = CalibrationPage(args.run_dir, lanes=args.lanes)
    try:
        server = make_server(page, port=args.port)
    except OSError as exc:
        raise ValueError(f"--port {args.port}: cannot listen on 127.0.0.1: {exc.strerror}") from None
    print(f"odin calibrate: {page.run.run_dir}: open {server.url}", flush=True)
    print("press Ctrl-C (or the page's Quit button) to stop", flush=True)
    if not args.no_browser:
        try:
            opened = webbrowser.open(server.url)
        except webbrowser.Error:
            opened = False
        if not opened:
            print("no browser found: open the address above", file=sys.stderr)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    for path, backup in page.saved:
        print(f"saved {path} (the old file is in {backup})")
    if not page.saved:
        print("nothing saved")
    return 0
