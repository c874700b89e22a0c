"""`odin track RUN_DIR`: track ODIN in a run's overhead video -> RUN/derived/track.csv + track.json."""

from __future__ import annotations

import json

from odin_id.cli._args import finite_float, whole


def register(sub):
    p = sub.add_parser(
        "track",
        help="track the vehicle in a run's overhead video (-> derived/track.csv)",
        description="Find ODIN in every frame of the run's video (background model, sub-pixel outline fit, "
        "Kalman gate, re-acquisition; lost frames are flagged, not guessed), undistort, map to the "
        "water surface with the homography of the [camera] points (RANSAC), correct for refraction "
        "down to the depth logged at each frame's time, and write RUN/derived/track.csv (t_s on the "
        "vehicle clock, frame, u_px, v_px, x_m, y_m, heading_rad, confidence, lost) and "
        "track.json (calibration residuals and checks, warnings, clock offset, summary). Without "
        "video.start_s in experiment.toml the video clock offset is estimated from the thruster and depth "
        "logs; with the lens known and no camera.position_m, the camera pose is estimated from the "
        "markings. Calibration warnings (docs/tracking.md) are printed on stderr.",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder (experiment.toml, video, depth.csv, ...)")
    p.add_argument(
        "--video-start",
        type=finite_float,
        metavar="S",
        default=None,
        help="vehicle-clock time of video frame 0 [s] (overrides video.start_s and the estimate)",
    )
    p.add_argument(
        "--overlay",
        metavar="out.mp4",
        default=None,
        help="also write the video with the detection, the gate and the track drawn on it",
    )
    p.add_argument(
        "--refraction",
        default="snell",
        choices=["snell", "straight", "surface"],
        help="depth correction: snell (default), straight (no refraction), surface (none)",
    )
    p.add_argument(
        "--no-silhouette",
        action="store_true",
        help="do not correct the offset of the sphere's outline centre from its centre's image",
    )
    p.add_argument(
        "--parallel",
        type=whole(1, 64),
        default=2,
        metavar="N",
        help="decode and track the video in N consecutive parts at once, one decoder each (default 2, "
        "for 2 cores; 1: one pass; parts are at least 5 s long)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print track.json's summary as one JSON object")
    p.set_defaults(func=run)


def run(args):
    from odin_id.stages.track import track_run, write_track
    from odin_id.video.track import TrackerSettings

    res = track_run(
        args.run_dir,
        video_start_s=args.video_start,
        refraction=args.refraction,
        silhouette=not args.no_silhouette,
        progress=not args.quiet,
        settings=TrackerSettings(segments=args.parallel),
    )
    if args.overlay:
        from odin_id.stages.track import write_overlay

        write_overlay(res, args.run_dir, args.overlay, progress=not args.quiet)
    csv_path, json_path = write_track(res, args.run_dir)
    info = res.info
    from odin_id.stage_warnings import print_warnings

    print_warnings(info["warnings"], "odin track")
    if args.json:
        print(
            json.dumps(
                {
                    "summary": info["summary"],
                    "clock": {k: v for k, v in info["clock"].items() if k != "details"},
                    "calibration": {
                        k: info["calibration"][k] for k in ("points", "inliers", "rmse_px", "max_px")
                    },
                    "warnings": info["warnings"],
                    "track_csv": str(csv_path),
                }
            )
        )
        return 0
    s, c, cal = info["summary"], info["clock"], info["calibration"]
    print(
        f"run {info['run']}: {res.message}; {s['acquisitions']} acquisition(s), heading in "
        f"{s['heading_frames']} frames"
    )
    print(
        f"calibration: {cal['inliers']}/{cal['points']} points, reprojection RMSE {cal['rmse_px']:.2f} px "
        f"(max {cal['max_px']:.2f} px), refraction {cal['refraction']}"
    )
    loo = cal["leave_one_out"]
    if loo.get("loo_rmse_cm") is not None:
        print(
            f"calibration check: leave-one-out miss RMSE {loo['loo_rmse_cm']:.1f} cm, max "
            f"{loo['loo_max_cm']:.1f} cm over {loo['points']} points"
        )
    else:
        print(f"calibration check: none possible with {loo['points']} points")
    pose = cal["pose"]
    if pose is not None:
        p, sd = pose["position_m"], pose["sd_m"]
        extra = f", {pose['distance_m']:.2f} m from the given one" if pose["distance_m"] is not None else ""
        print(
            f"camera from the markings: ({p[0]:.2f}, {p[1]:.2f}) m, {p[2]:.2f} m above the water "
            f"(1 sd {sd[0]:.2f}, {sd[1]:.2f}, {sd[2]:.2f} m){extra}; refraction uses the "
            f"{cal['camera_position_source']} position"
        )
    unc = c.get("uncertainty_s")
    if c["source"] != "estimated":
        unc = ""
    elif isinstance(unc, (int, float)) and unc == unc:
        unc = f" +- {unc:.3f} s"
    else:
        unc = " (uncertain: too little motion in the video to check it)"
    print(
        f"clock: video frame 0 at vehicle time {c['video_start_s']:.3f} s{unc} ({c['source']}, {c['method']})"
    )
    print(f"speed: {s['tracking_fps']:.0f} frames/s tracking, {s['overall_fps']:.0f} frames/s overall")
    print(f"written {csv_path} and {json_path}")
    if args.overlay:
        print(f"overlay written to {args.overlay}")
    return 0
