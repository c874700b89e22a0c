"""SIGTERM is handled like Ctrl-C: `odin` exits 143 with one line, removes its temporary files, stops its
forked workers and keeps the previous outputs; a forked part never outlives its parent.

Each test runs a real `odin` process (or a parent of a ForkedPart) and inspects it from outside: its exit
status and stderr, the run folder's files, and the kernel's process table (/proc) for its children.
A patched writer or worker (in the child process only) holds the command at the moment under test, so
the signal lands there every time.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import _idsim
import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and fork: Linux")

TESTS = Path(__file__).resolve().parent


def _wait_for(path, proc, timeout=60.0):
    t0 = time.monotonic()
    while not Path(path).exists():
        if proc.poll() is not None:
            raise AssertionError(f"the command ended first: {proc.returncode}, {proc.stderr.read()}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.02)


def _running(pid):
    """Whether process `pid` exists and is not a zombie (a zombie has ended; its parent reaps it)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _children(pid):
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            if int(stat[stat.rindex(")") + 2 :].split()[1]) == pid:
                out.append(int(p.name))
    return out


def _hidden(folder):
    return sorted(str(p) for p in Path(folder).rglob(".*") if ".previous" not in p.parts)


def _start(script, *args):
    env = dict(os.environ, PYTHONPATH=str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(script), *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


_FUSE_HELD_IN_WRITE = """
    import sys, time
    from pathlib import Path
    import pandas as pd

    def held(self, path, *a, **k):  # state.csv half written, then held
        Path(path).write_text("t_s\\n")
        Path(sys.argv[2]).write_text(str(path))
        time.sleep(60)

    pd.DataFrame.to_csv = held
    from odin_id.cli.main import main
    sys.exit(main(["fuse", sys.argv[1]]))
"""


def test_sigterm_while_fuse_writes_removes_its_temporaries_and_keeps_the_previous_set(tmp_path):
    from odin_id.cli.main import main
    from odin_id.stage_outputs import require_stage

    d = _idsim.write_run(_idsim.make_run(20.0, 1), tmp_path / "r")
    assert main(["fuse", str(d)]) == 0
    der = d / "derived"
    before = {p.name: p.read_bytes() for p in der.iterdir() if p.is_file()}
    marker = tmp_path / "writing"
    proc = _start(_FUSE_HELD_IN_WRITE, d, marker)
    _wait_for(marker, proc)
    assert Path(marker.read_text()).exists()  # the temporary being written
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 143
    assert err.strip().splitlines() == ["odin fuse: terminated (SIGTERM); unfinished outputs removed"]
    assert not Path(marker.read_text()).exists() and not _hidden(der)
    assert {p.name: p.read_bytes() for p in der.iterdir() if p.is_file()} == before
    require_stage(d, "fuse")


_TRACK_HELD_IN_WORKER = """
    import sys, time
    from pathlib import Path
    import odin_id.video.parts as parts

    real = parts.track_part

    def held(*a, **k):  # in the forked worker: say so, then hold
        Path(sys.argv[2]).write_text(str(__import__("os").getpid()))
        time.sleep(60)
        return real(*a, **k)

    parts.track_part = held
    from odin_id.cli.main import main
    sys.exit(main(["track", sys.argv[1], "--parallel", "2", "--quiet"]))
"""


@pytest.fixture(scope="module")
def video_run(tmp_path_factory):
    """A synthetic run with an 11 s video (two tracking parts of at least 5 s), tracked once."""
    from odin_id.cli.main import main

    run = tmp_path_factory.mktemp("sig") / "run"
    plan = TESTS.parent / "data" / "plans" / "surge_6m.json"
    args = ["synth", str(run), "--plan", str(plan), "--seconds", "11", "--size", "640x360", "--quiet"]
    assert main(args) == 0
    assert main(["track", str(run), "--quiet"]) == 0
    return run


@pytest.mark.slow
def test_sigterm_during_track_stops_the_forked_worker(video_run, tmp_path):
    from odin_id.stage_outputs import require_stage

    der = video_run / "derived"
    before = {p.name: p.read_bytes() for p in der.iterdir() if p.is_file()}
    marker = tmp_path / "worker"
    proc = _start(_TRACK_HELD_IN_WORKER, video_run, marker)
    _wait_for(marker, proc)
    worker = int(marker.read_text())
    assert worker in _children(proc.pid) and _running(worker)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 143 and time.monotonic() - t0 < 5.0
    assert err.strip().splitlines()[-1] == "odin track: terminated (SIGTERM); unfinished outputs removed"
    assert not _running(worker)
    assert not _hidden(der) and not (der / "track.lock").exists()
    assert {p.name: p.read_bytes() for p in der.iterdir() if p.is_file()} == before
    require_stage(video_run, "track")


_PART_PARENT = """
    import sys, time
    from odin_id.parallel import ForkedPart, fork_context

    part = ForkedPart(fork_context(), print, time.sleep, (60,))
    print(part.proc.pid, flush=True)
    time.sleep(60)
"""


def test_a_forked_part_dies_with_its_parent():
    """The parent is killed outright (SIGKILL: no clean-up of its own runs); its child, sleeping in its
    prepare step, ends within a second or two (the kernel's parent-death signal)."""
    proc = _start(_PART_PARENT)
    child = int(proc.stdout.readline())
    assert _running(child)
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    while _running(child) and time.monotonic() - t0 < 3.0:
        time.sleep(0.02)
    assert not _running(child)


def test_sigterm_handler_is_restored_after_main(tmp_path):
    """main() installs its SIGTERM handler for the command only (it may run inside another program)."""
    from odin_id.cli.main import main

    old = signal.getsignal(signal.SIGTERM)
    main(["fuse", str(tmp_path / "nothing")])
    assert signal.getsignal(signal.SIGTERM) is old


def test_pool_workers_stopped_by_their_pool_print_no_traceback(tmp_path):
    """A multiprocessing pool forked inside a command (the planners' multi-start) inherits the command's
    SIGTERM handler; when the pool stops its workers with SIGTERM they die quietly, as SIGTERM's default
    would, instead of raising the command's Terminated and printing a traceback."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        """
        import multiprocessing as mp, time
        from odin_id.cli.main import _sigterm_as_interrupt

        def slow(x):
            time.sleep(30)

        with _sigterm_as_interrupt():
            pool = mp.get_context("fork").Pool(2)
            pool.map_async(slow, range(2))
            time.sleep(1.0)
            pool.terminate()
            pool.join()
        print("done")
        """
    )
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "done"
    assert "Traceback" not in p.stderr and "Terminated" not in p.stderr, p.stderr
