"""`odin day`'s tracking in parts as Dask tasks (odin_id.stages.day.TrackPartTask).

The reference is the single-run command: `odin track RUN` (its parts in forked processes, joined by
odin_id.video.parts). A day's track task on a Dask cluster, its second part a task of its own, must write
the same track.csv byte for byte, on one worker (the part runs in the slot the waiting track task gives
up) and on two.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from odin_id.cli.main import main

distributed = pytest.importorskip("distributed")

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 12 s plan run at 640x360: two parts of at least 5 s (the tracker's default split)."""
    from odin_id.stages.synth import SynthConfig, generate_run

    out = tmp_path_factory.mktemp("parts") / "run"
    cfg = SynthConfig(
        plan_path=str(PLAN), seconds=12.0, size=(640, 360), seed=3, known_clock=True, progress=False
    )
    generate_run(out, cfg)
    return out


def _copy(run, where):
    shutil.copytree(run, where, ignore=shutil.ignore_patterns("derived"))
    return where


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_day_track_in_part_tasks_equals_odin_track(run, tmp_path, workers):
    from odin_id.runs import read_experiment
    from odin_id.stages.day import DayRun, track_task
    from odin_id.video.frames import frame_times
    from odin_id.video.parts import segment_bounds
    from odin_id.video.track import TrackerSettings

    st = TrackerSettings()
    ft = frame_times(read_experiment(run).video_path)
    assert len(segment_bounds(ft.n_frames, ft.fps, st.segments, st.segment_min_s)) == 2

    ref = _copy(run, tmp_path / "ref")
    assert main(["track", str(ref), "--quiet"]) == 0
    day = _copy(run, tmp_path / "day")
    with (
        distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        with distributed.get_task_stream(client) as ts:
            res = client.submit(track_task, DayRun("day", day, "plan"), set(), 1, pure=False).result()
    assert res.status == "ran", res.error
    keys = [d["key"] for d in ts.data]
    assert sum(k.startswith("odin-trackpart-") for k in keys) == 1, keys
    assert (day / "derived/track.csv").read_bytes() == (ref / "derived/track.csv").read_bytes()
