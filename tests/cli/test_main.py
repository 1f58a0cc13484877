"""The CLI layer: every failure becomes one line on stderr and an exit code."""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import granshear
from granshear.cli import main

SRC = Path(granshear.__file__).parent


def _patched_run(monkeypatch, exc):
    """Make ``granshear model flow-curve`` raise ``exc`` from inside the command."""
    import granshear.cli.model as m

    def boom(*a, **k):
        raise exc
    monkeypatch.setattr(m, "flow_curve", boom)


@pytest.mark.parametrize("exc, code, words", [
    (PermissionError(13, "Permission denied", "/data/in.csv"), 2, ["'/data/in.csv'", "Permission denied"]),
    (OSError(28, "No space left on device", "/data/out.csv"), 2, ["No space left", "free some space"]),
    (KeyboardInterrupt(), 130, ["interrupted"]),
    (MemoryError(), 1, ["out of memory"]),
    (ZeroDivisionError("x"), 1, ["internal error", "ZeroDivisionError", "-v"]),
])
def test_failures_are_one_line_and_an_exit_code(monkeypatch, tmp_path, capsys, exc, code, words):
    _patched_run(monkeypatch, exc)
    out = tmp_path / "fc.csv"
    assert main(["model", "flow-curve", "-o", str(out)]) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("granshear model: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    assert list(tmp_path.iterdir()) == []


def test_internal_error_shows_traceback_with_verbose(monkeypatch, tmp_path):
    _patched_run(monkeypatch, ZeroDivisionError("x"))
    with pytest.raises(ZeroDivisionError):
        main(["-v", "model", "flow-curve", "-o", str(tmp_path / "fc.csv")])


def test_interrupt_while_writing_leaves_nothing(monkeypatch, tmp_path, capsys):
    """Ctrl-C inside the atomic writer: no final file, no hidden .part file."""
    import granshear.io as io

    real_dump = io.json.dump

    def dump_then_interrupt(*a, **k):
        real_dump(*a, **k)
        raise KeyboardInterrupt
    monkeypatch.setattr(io.json, "dump", dump_then_interrupt)
    out = tmp_path / "profile.json"
    assert main(["model", "profile", "--U", "0.5", "-o", str(out)]) == 130
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_fails_before_the_work(tmp_path, capsys):
    # a path whose folder is a file: cannot hold a new file, whoever runs the test
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    assert main(["model", "flow-curve", "-o", str(blocker / "fc.csv")]) == 2
    err = capsys.readouterr().err
    assert "fc.csv" in err and "Traceback" not in err and err.count("\n") == 1


def test_output_that_is_a_folder(tmp_path, capsys):
    (tmp_path / "x.csv").mkdir()
    assert main(["model", "flow-curve", "-o", str(tmp_path / "x.csv")]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_outputs_respect_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        assert main(["model", "flow-curve", "-o", str(tmp_path / "fc.csv")]) == 0
    finally:
        os.umask(old)
    for p in tmp_path.iterdir():
        assert (p.stat().st_mode & 0o777) == 0o644, (p, oct(p.stat().st_mode))


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            yield "." * node.level + mod, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def test_no_library_module_imports_the_cli():
    offenders = []
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC)
        if rel.parts[0] == "cli":
            continue
        for mod, names in _imports(path):
            bare = mod.lstrip(".")
            if (bare == "cli" or bare.endswith(".cli") or bare.startswith("granshear.cli")
                    or bare.startswith("cli.") or (bare == "" and "cli" in names)):
                offenders.append(f"{rel}: {mod} {names}")
    assert offenders == []


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_demo_leaves_no_folder(tmp_path, sig, code):
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "granshear.cli", "demo", "--out", str(out),
                             "--frames", "200", "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "movie.tif").exists() and time.monotonic() < deadline:
        time.sleep(0.05)   # wait until the demo is writing
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, name", [
    (["model", "flow-curve", "--force", "-o"], "fc.csv"),
    (["model", "profile", "--U", "0.5", "--force", "-o"], "profile.json"),
    (["model", "flow-curve", "--force", "--plot"], "fc.png"),
])
def test_interrupt_before_the_rename_keeps_the_old_file(monkeypatch, tmp_path, argv, name):
    """README: "every output is written atomically".  Ctrl-C after the new content is
    complete but before it is renamed into place (the last moment of a write), with
    --force over an existing file: the old file is intact, byte for byte, and no
    temporary is left beside it."""
    import granshear.io as gio

    out = tmp_path / name
    out.write_bytes(b"old content\n")

    def interrupted(src, dst):
        assert Path(src).stat().st_size > 0       # the new content was written
        raise KeyboardInterrupt
    monkeypatch.setattr(gio.os, "replace", interrupted)
    assert main([*argv, str(out)]) == 130
    assert out.read_bytes() == b"old content\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_interrupt_hidden_inside_another_exception(monkeypatch, tmp_path, capsys):
    """Ctrl-C during an extension's initialisation surfaces as ImportError from it."""
    def boom(*a, **k):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise ImportError("initialization failed") from ki
    import granshear.cli.model as m
    monkeypatch.setattr(m, "flow_curve", boom)
    assert main(["model", "flow-curve", "-o", str(tmp_path / "fc.csv")]) == 130
    assert "interrupted" in capsys.readouterr().err


def test_no_redelivery_thread_outlives_the_command():
    # a signal starts a thread that re-sends it until main has caught it; if that thread
    # outlived the command, one of its signals could land while the process exits, under
    # the default handler (exit -2 instead of 130: seen once in the demo's SIGINT test)
    import threading

    from granshear.cli import _SIGNALS, _signals_raise

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    before = set(threading.enumerate())
    try:
        with pytest.raises(KeyboardInterrupt):
            with _signals_raise():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)
        alive = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        assert alive == []
    finally:
        _SIGNALS["handled"] = True   # let a surviving thread (a regression) stop quietly
        for s, h in saved.items():
            signal.signal(s, h)


@pytest.mark.parametrize("final", [True, False])
def test_a_caught_signal_ends_the_process_command_with_signals_ignored(final):
    # the process's own command (final: main() of the entry point) ignores both signals
    # once one has been caught, so that a late one cannot raise outside every handler
    # while it exits with 130 (the demo's SIGINT test died with -2 under load); an
    # in-process caller gets its own handlers back
    from granshear.cli import _SIGNALS, _signals_raise

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with pytest.raises(KeyboardInterrupt):
            with _signals_raise(final):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)
        after = {s: signal.getsignal(s) for s in saved}
        if final:
            assert after == {s: signal.SIG_IGN for s in saved}
        else:
            assert after == saved
        # without a signal the caller's handlers come back in both cases
        for s, h in saved.items():
            signal.signal(s, h)
        with _signals_raise(final):
            pass
        assert {s: signal.getsignal(s) for s in saved} == saved
    finally:
        _SIGNALS["handled"] = True
        for s, h in saved.items():
            signal.signal(s, h)
