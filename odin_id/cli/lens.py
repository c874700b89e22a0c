"""`odin lens INPUT... --board checkerboard:COLSxROWS:SQUARE_MM --out lens.toml`: a camera's lens file."""

from __future__ import annotations

import argparse
import json

from odin_id.cli._args import number, whole

_EPILOG = """\
example:
  odin lens day/board.mp4 --board checkerboard:9x6:25 --out day/lens.toml
  odin lens day/board_shots/ --board checkerboard:9x6:25 --fisheye --out day/lens.toml

then point the runs at it: experiment.toml [camera] lens = "../lens.toml". Check day/lens.png: the
corners should reach every part of the sensor, the corners of the image above all. See docs/lens.md."""


def register(sub):
    p = sub.add_parser(
        "lens",
        help="measure a camera's lens on a filmed checkerboard (-> lens.toml, lens.png)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Find a printed checkerboard in a video filmed in air with the pool camera (every "
        "few frames) or in images, choose up to --max-views well-spread views (covering the sensor, "
        "varying the board's tilt and distance), fit the lens with OpenCV (cv2.calibrateCamera: k1 k2 "
        "p1 p2 k3; --fisheye: cv2.fisheye, k1..k4) and write the camera matrix, the distortion, the "
        "image size, the RMS and held-out reprojection errors to --out, with a coverage figure beside "
        "it (same name, .png). Refuses (nothing written) a board found in too few views, inputs of "
        "different sizes, and a fit whose RMS error is above --max-rms.",
        epilog=_EPILOG,
    )
    p.add_argument(
        "inputs", nargs="+", metavar="INPUT", help="board video(s), image(s) or folder(s) of images"
    )
    p.add_argument(
        "--board",
        required=True,
        metavar="checkerboard:COLSxROWS:MM",
        help="the board: INNER corners across x down (as OpenCV counts them) and the square side [mm], "
        "e.g. checkerboard:9x6:25 for a board of 10 x 7 squares",
    )
    p.add_argument(
        "--fisheye", action="store_true", help="fit the fisheye model (action cameras, > ~120 deg)"
    )
    p.add_argument(
        "--out", default="lens.toml", metavar="lens.toml", help="lens file to write (default lens.toml)"
    )
    p.add_argument(
        "--max-views",
        type=whole(8, 1000),
        default=30,
        metavar="N",
        help="most views the fit uses (default 30)",
    )
    p.add_argument(
        "--stride",
        type=whole(1, 100000),
        default=None,
        metavar="K",
        help="search every K-th video frame (default: about 300 frames per video)",
    )
    p.add_argument(
        "--max-rms",
        type=number(0, 100, low_open=True, unit="px"),
        default=1.0,
        metavar="PX",
        help="refuse a fit whose RMS reprojection error is above PX (default 1)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run)


def run(args):
    from odin_id.stages.lens import calibrate_lens, write_lens_outputs

    res = calibrate_lens(
        args.inputs,
        args.board,
        fisheye=args.fisheye,
        max_views=args.max_views,
        stride=args.stride,
        max_rms_px=args.max_rms,
        progress=not args.quiet,
    )
    toml_path, png_path = write_lens_outputs(res, args.out)
    lens = res.lens
    K = lens.matrix
    if args.json:
        print(
            json.dumps(
                {
                    "lens": str(toml_path),
                    "figure": str(png_path),
                    "model": lens.model,
                    "image_size": list(lens.image_size),
                    "fx": float(K[0, 0]),
                    "fy": float(K[1, 1]),
                    "cx": float(K[0, 2]),
                    "cy": float(K[1, 2]),
                    "distortion": [float(d) for d in lens.distortion],
                    "rms_px": lens.rms_px,
                    "holdout_rms_px": res.holdout_rms_px,
                    "views": lens.views,
                    "detected": res.detected,
                    "scanned": res.scanned,
                    "coverage": res.coverage,
                }
            )
        )
        return 0
    print(
        f"{toml_path}: {lens.model} lens, {lens.image_size[0]}x{lens.image_size[1]}, "
        f"f = {K[0, 0]:.1f}/{K[1, 1]:.1f} px, centre ({K[0, 2]:.1f}, {K[1, 2]:.1f}) px"
    )
    print(
        f"  {lens.views} views of {res.detected} with the board ({res.scanned} searched), RMS "
        f"{lens.rms_px:.3f} px, held out {res.holdout_rms_px:.3f} px, sensor coverage "
        f"{100 * res.coverage:.0f} %"
    )
    if res.dropped:
        print(f"  dropped {len(res.dropped)} outlier view(s): {', '.join(res.dropped)}")
    print(f"  coverage figure: {png_path}")
    return 0
