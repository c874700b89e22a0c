"""`odin fuse RUN_DIR`: Kalman filter + RTS smoother over the run's track, depth and IMU logs."""

from __future__ import annotations

import json

from odin_id.cli._args import number


def register(sub):
    p = sub.add_parser(
        "fuse",
        help="smooth video track + depth + IMU into states with standard deviations",
        description="Fuse a run folder: a constant-acceleration Kalman filter and Rauch-Tung-Striebel smoother "
        "over derived/track.csv (x, y, heading), the depth log and the IMU angles, each at its own "
        "rate and noise, with gaps, Mahalanobis gating and angle wrap-around. Writes "
        "RUN_DIR/derived/state.csv (eta, nu, Omega, accelerations and a standard deviation for each, "
        "on a uniform time base) and derived/fusion.json. Noise levels: the [fusion] table of "
        "experiment.toml over the documented sensor specs, or, with --estimate-noise, estimated "
        "from the run itself by maximum likelihood over the filter's innovations (docs/fusion.md).",
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder with derived/track.csv (from `odin track`)")
    p.add_argument(
        "--rate",
        type=number(0, 1000, low_open=True, unit="Hz"),
        metavar="HZ",
        help="output rate [Hz] (default 50; at most 1000)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--estimate-noise",
        dest="estimate_noise",
        action="store_true",
        default=None,
        help="estimate every sensor channel's noise sd and every axis' process noise from the data "
        "(maximum likelihood; a few seconds on a 5-minute run) and fuse with them; the estimates "
        "and the defaults they replace are printed and written to fusion.json "
        "(default: experiment.toml [fusion] estimate_noise, else off)",
    )
    g.add_argument(
        "--no-estimate-noise",
        dest="estimate_noise",
        action="store_false",
        help="use the configured / documented noise even if experiment.toml asks for estimation",
    )
    p.add_argument(
        "--estimate-axes",
        metavar="AXES",
        help="with --estimate-noise: only these comma-separated axes (x,y,z,roll,pitch,yaw), e.g. "
        "z,roll,pitch to estimate the depth and IMU noise and keep the video at its documented "
        "level (default: experiment.toml [fusion] estimate_axes, else all)",
    )
    p.add_argument("--json", action="store_true", help="print the fusion summary as JSON")
    p.set_defaults(func=run)


def run(args):
    from dataclasses import replace

    from odin_id.fusion import noise_from_config
    from odin_id.runs import read_experiment
    from odin_id.stages.fuse import fuse_run

    noise = None
    if args.rate is not None or args.estimate_axes is not None:
        if args.estimate_axes is not None and args.estimate_noise is not True:
            raise ValueError("--estimate-axes needs --estimate-noise")
        exp = read_experiment(args.run_dir)
        noise = noise_from_config(exp.extra.get("fusion"), where=f"{exp.experiment_path} [fusion]")
        if args.rate is not None:
            noise = replace(noise, rate_hz=args.rate)
        if args.estimate_axes is not None:
            try:
                noise = replace(noise, estimate_axes=args.estimate_axes)
            except ValueError as exc:
                raise ValueError(f"--estimate-axes: {exc}") from None
    res = fuse_run(args.run_dir, noise, estimate_noise=args.estimate_noise)
    from odin_id.stage_warnings import print_warnings

    print_warnings(res.summary["warnings"], "odin fuse")
    s = res.summary
    if args.json:
        print(json.dumps(s, default=float))
        return 0
    print(
        f"fused {args.run_dir}: {s['t_start_s']:.2f} .. {s['t_end_s']:.2f} s at {s['rate_hz']:g} Hz "
        f"({s['n_out']} states) -> derived/state.csv, derived/fusion.json"
    )
    if "noise_estimate" in s:
        _print_noise_estimate(s["noise_estimate"])
    for name, c in s["sources"].items():
        extra = (
            f", {c['not_used_rate_limited']} not used (IMU rate limit)"
            if "not_used_rate_limited" in c
            else ""
        )
        if c.get("outliers_removed"):
            extra += f", {c['outliers_removed']} outliers removed (wrong-end reads)"
        print(
            f"  {name:14s} {c['used']:6d} used, {c['rejected_by_gate']:4d} rejected by the gate, "
            f"normalised innovation RMS {c['normalised_innovation_rms']:.2f}{extra}"
        )
    b, vh = s.get("imu_yaw_bias", {}), s.get("video_heading", {})
    if vh.get("usable") is False:
        print(
            f"  video heading not used: only {vh.get('agreement_with_imu', 0.0):.0%} of the headings agree "
            "with the IMU within 10 deg; the IMU yaw is trusted at its specified noise"
        )
    elif b.get("estimated"):
        print(
            f"  IMU yaw bias {b['mean_deg']:+.2f} deg (drift {b['drift_deg']:+.2f} deg over the run); video heading "
            f"offset {vh['offset_rad'] * 57.29578:+.1f} deg, scatter {vh['scatter_deg']:.1f} deg"
            + ("" if "noise_estimate" in s else " (used as its noise)")
        )
    else:
        print(
            "  IMU yaw bias not estimated (too little overlap with the video heading): IMU yaw noise >= 3 deg"
        )
    if any(s.get("gate_reopened", {}).values()):
        print(
            "  gate reopened (filter was lost) on: "
            + ", ".join(f"{a} x{n}" for a, n in s["gate_reopened"].items() if n)
        )
    if "truth_rmse" in s:
        for k in ("smoother", "filter"):
            e = s["truth_rmse"][k]
            print(
                f"  vs truth ({k}): position {100 * e['horizontal_position_m']:.2f} cm, depth "
                f"{100 * e['depth_m']:.2f} cm, body velocity "
                f"{', '.join(f'{100 * v:.2f}' for v in e['body_velocity_mps'])} cm/s, roll/pitch/yaw "
                f"{e['roll_deg']:.2f}/{e['pitch_deg']:.2f}/{e['yaw_deg']:.2f} deg"
            )
    return 0


def _print_noise_estimate(ne):
    win = ne["windows_s"]
    span = sum(b - a for a, b in win)
    print(
        f"  noise estimated from the data (maximum likelihood over the innovations, {ne['seconds']:.1f} s, "
        f"{len(win)} window{'s' if len(win) > 1 else ''}, {span:.0f} s of data):"
    )
    for name, c in ne["channels"].items():
        k, u = (100.0, "cm") if c["unit"] == "m" else (1.0, "deg")
        state = f"{c['samples']:6d} samples" if c["estimated"] else "  not estimated (default kept)"
        print(f"    {name:14s} sd {k * c['sd']:7.3f} {u:3s} (default {k * c['default_sd']:7.3f} {u}) {state}")
    for axis, p in ne["process"].items():
        state = "" if p["estimated"] else "   not estimated (default kept)"
        if "jerk_fast" in p:
            state += f"; while spinning (IMU rate limited) {p['jerk_fast']:.3g}"
        print(f"    jerk {axis:9s} {p['jerk']:10.3g} {p['unit']:9s} (default {p['default_jerk']:.3g}){state}")
    for axis, why in list(ne["kept_default"].items()) + list(ne.get("at_search_bound", {}).items()):
        print(f"    {axis}: {why}")
