"""odin_id._cc: the C compiler invocation shared by the FMU packager and the planners, its cache."""

import ctypes
import shutil

import pytest

from odin_id._cc import CompileError, cached_library, compile_shared

SOURCE = "double twice(double x) { return 2.0 * x; }\n"

needs_cc = pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cc")), reason="no C compiler")


@needs_cc
def test_compile_shared_builds_a_library(tmp_path):
    (tmp_path / "f.c").write_text(SOURCE)
    command = compile_shared(tmp_path, ["f.c"], tmp_path / "f.so")
    assert "f.c" in command and "-shared" in command
    lib = ctypes.CDLL(str(tmp_path / "f.so"))
    lib.twice.restype, lib.twice.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.twice(1.25) == 2.5


def test_compile_errors_carry_the_compiler_output(tmp_path):
    cc = tmp_path / "broken-cc"
    cc.write_text("#!/bin/sh\necho 'f.c:1:1: error: simulated' >&2\nexit 3\n")
    cc.chmod(0o755)
    (tmp_path / "f.c").write_text(SOURCE)

    class NothingBuilt(CompileError):
        not_written = "nothing built"

    with pytest.raises(
        NothingBuilt, match=r"failed \(exit status 3\); nothing built\. Compiler output"
    ) as exc:
        compile_shared(tmp_path, ["f.c"], tmp_path / "f.so", cc=str(cc), error=NothingBuilt)
    assert "error: simulated" in exc.value.compiler_output
    with pytest.raises(CompileError, match="not found"):
        compile_shared(tmp_path, ["f.c"], tmp_path / "f.so", cc=str(tmp_path / "no-such-cc"))


@needs_cc
def test_cached_library_builds_once_and_falls_back_to_none(tmp_path, monkeypatch):
    monkeypatch.setenv("ODIN_CACHE_DIR", str(tmp_path / "cache"))
    calls = []

    def source():
        calls.append(1)
        return SOURCE

    lib = cached_library("twice", source, "key-1", "test")
    assert lib is not None and lib.parent == tmp_path / "cache" / "test" and lib.name.startswith("twice_")
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))  # a cached library needs no compiler
    assert cached_library("twice", source, "key-1", "test") == lib
    assert len(calls) == 1
    assert cached_library("twice", source, "key-2", "test") is None  # a new key needs one
