"""The compile cache: one compile per library however many processes start together, nothing partial
left by a killed compile, corrupt libraries rebuilt, cached libraries loaded without building, and a
failed compiler reported as the virtual machine it falls back to."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from impc_gym.core import codegen

ROOT = Path(__file__).resolve().parents[1]

# A child process that compiles one small function under a key and prints its value at x = 0.5.
CHILD = textwrap.dedent("""
    import sys
    import casadi as ca
    from impc_gym.core.codegen import compiled

    def build():
        x = ca.SX.sym("x")
        return ca.Function("cache_probe", [x], [ca.sin(x) * ca.exp(x) + x**3])

    f = compiled(build, key=("probe", float(sys.argv[1])), name="cache_probe", description="a probe")
    print(repr(float(f(0.5)[0][0])), f.compiled)
""")


def counting_compiler(tmp_path: Path, delay: float = 0.0) -> Path:
    """A ``CC`` that logs each run (one line per compile) to ``runs.log``, waits ``delay`` s, then compiles."""
    script = tmp_path / "cc-counting"
    script.write_text(f"#!/bin/sh\necho run >> {tmp_path / 'runs.log'}\nsleep {delay}\nexec cc \"$@\"\n")
    script.chmod(0o755)
    return script


def child_env(tmp_path: Path, cc: Path) -> dict:
    return {**os.environ, "IMPC_GYM_CACHE": str(tmp_path / "cache"), "CC": str(cc), "IMPC_GYM_JIT": "1",
            "PYTHONPATH": str(ROOT)}


def compile_runs(tmp_path: Path) -> int:
    log = tmp_path / "runs.log"
    return len(log.read_text().splitlines()) if log.exists() else 0


def expected(x: float = 0.5) -> float:
    return float(np.sin(x) * np.exp(x) + x**3)


def test_two_processes_on_an_empty_cache_compile_once(tmp_path):
    env = child_env(tmp_path, counting_compiler(tmp_path, delay=1.0))
    children = [subprocess.Popen([sys.executable, "-c", CHILD, "1"], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [child.communicate(timeout=120) for child in children]
    assert all(child.returncode == 0 for child in children), outputs
    assert compile_runs(tmp_path) == 1
    for stdout, _ in outputs:
        value, was_compiled = stdout.split()
        assert float(value) == pytest.approx(expected(), rel=1e-14) and was_compiled == "True"
    # Exactly one process said it compiles; the other said it waits for it (or came after it), and loaded.
    assert sum("impc_gym: compiling a probe" in stderr for _, stderr in outputs) == 1
    assert sum("waiting for another process compiling a probe" in stderr for _, stderr in outputs) <= 1


def test_a_compile_killed_by_sigkill_leaves_the_cache_usable(tmp_path):
    env = child_env(tmp_path, counting_compiler(tmp_path, delay=30.0))
    child = subprocess.Popen([sys.executable, "-c", CHILD, "2"], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 60
    while compile_runs(tmp_path) == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert compile_runs(tmp_path) == 1, "the compiler never started"
    os.killpg(child.pid, signal.SIGKILL)  # the child and its compiler, mid-compile
    child.wait(timeout=30)
    cache = tmp_path / "cache"
    assert not list(cache.glob("*.so")), "a killed compile left a library in place"
    env = child_env(tmp_path, counting_compiler(tmp_path))
    done = subprocess.run([sys.executable, "-c", CHILD, "2"], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert float(done.stdout.split()[0]) == pytest.approx(expected(), rel=1e-14)
    assert compile_runs(tmp_path) == 2
    assert not list(cache.glob(".build-*")), "the dead process's build folder was not removed"
    assert not list(cache.glob("*.c")) and not list(cache.glob("*.tmp"))


def test_a_corrupt_library_is_detected_and_rebuilt(tmp_path):
    env = child_env(tmp_path, counting_compiler(tmp_path))
    first = subprocess.run([sys.executable, "-c", CHILD, "3"], env=env, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    (library,) = (tmp_path / "cache").glob("cache_probe_*.so")
    data = bytearray(library.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])
    library.write_bytes(bytes(data))
    again = subprocess.run([sys.executable, "-c", CHILD, "3"], env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert compile_runs(tmp_path) == 2
    assert float(again.stdout.split()[0]) == pytest.approx(expected(), rel=1e-14)


def test_a_cached_library_loads_without_building(tmp_path, monkeypatch):
    monkeypatch.setenv("IMPC_GYM_CACHE", str(tmp_path / "cache"))
    x = ca.SX.sym("x", 2)
    function = ca.Function("cached_twice", [x], [ca.vertcat(x[0] * x[1], ca.cos(x[0]))])
    first = codegen.compiled(lambda: function, key=("two", 1), name="cached_twice")
    # A fresh process would find the library on disk: forget this process's handles.
    monkeypatch.setattr(codegen, "_LOADED", {})

    def must_not_build():
        raise AssertionError("a cached library was built again")

    second = codegen.compiled(must_not_build, key=("two", 1), name="cached_twice")
    assert second.compiled and second.function is None
    assert np.array_equal(first([0.3, 2.0])[0], second([0.3, 2.0])[0])
    assert second.output_shapes == [(2, 1)]


def test_a_failing_compiler_falls_back_and_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv("IMPC_GYM_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "/bin/false")
    monkeypatch.setattr(codegen, "_FAILED_COMPILERS", set())
    assert codegen.evaluation_mode() == "c"
    x = ca.SX.sym("x")
    f = codegen.compiled(ca.Function("falls_back", [x], [2 * x]))
    assert not f.compiled and float(f(1.5)[0][0]) == 3.0
    assert codegen.evaluation_mode() == "vm"


def test_a_key_names_its_inputs_exactly():
    a = codegen.library_key("f", ("settings", 0.1))
    assert a == codegen.library_key("f", ("settings", 0.1))
    assert a != codegen.library_key("f", ("settings", 0.1 + 1e-16 * 2))
    assert a != codegen.library_key("g", ("settings", 0.1))
