"""Profiles of a track file read in frame windows = compute_profiles of the whole table."""

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InputDataError
from granshear.measure.batch import checkpoint_path
from granshear.measure.profiles import compute_profiles, synthetic_tracks
from granshear.measure.profiles_stream import _scan, is_frame_sorted, profiles_of_file

RTOL = 1e-15  # the module docstring claims ~1e-15 (measured: 0, bit-identical); was 1e-12


def _close(a, b, path=""):
    """Recursive equality of metadata, floats to RTOL."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=RTOL,
                                                                 abs_tol=1e-300), path
    else:
        assert a == b, path


def _same(res, ref):
    assert list(res.table.columns) == list(ref.table.columns)
    np.testing.assert_allclose(res.table.to_numpy(float), ref.table.to_numpy(float),
                               rtol=RTOL, atol=0, equal_nan=True)
    _close(res.metadata, ref.metadata)


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    """One synthetic flow as three frame-sorted track files: the (frame, particle) orders
    compute_profiles walks differ (dense grid, compacted ids, frame by frame)."""
    tr, truth = synthetic_tracks(n_frames=200, rng=np.random.default_rng(4), with_ep=True)
    folder = tmp_path_factory.mktemp("stream")
    out = {}
    for name, t in {"grid": tr, "compact": tr.assign(particle=tr["particle"] * 100003),
                    "walk": tr.assign(particle=tr["particle"] * 100003 + tr["frame"] // 7)}.items():
        t = t.sort_values(["frame", "particle"], ignore_index=True)
        p = folder / f"{name}.parquet"
        t.to_parquet(p, index=False)
        t.to_csv(folder / f"{name}.csv", index=False)
        out[name] = (t, p)
    return out, truth


@pytest.mark.parametrize("mode", ["grid", "compact", "walk"])
def test_windows_give_compute_profiles(tables, mode):
    out, truth = tables
    t, p = out[mode]
    assert _scan(p, 1 << 20)["mode"] == mode
    kw = {"center": truth["center"], "inner_radius": truth["inner_radius"],
          "grain_diameter": truth["grain_diameter"], "rng": 3}
    for ns in ("auto", "lag", "pooled", "ep"):
        ref = compute_profiles(t, noise_source=ns, **kw)
        for path, rows in ((p, 3000), (p.with_suffix(".csv"), 50_000)):
            _same(profiles_of_file(path, noise_source=ns, window_rows=rows, **kw), ref)
    ref = compute_profiles(t, static_error=0.0, **kw)  # no noise correction
    _same(profiles_of_file(p, static_error=0.0, window_rows=7000, **kw), ref)
    est = {"center": None, "inner_radius": None, "grain_diameter": truth["grain_diameter"],
           "rng": 3}
    _same(profiles_of_file(p, window_rows=5000, **est), compute_profiles(t, **est))


@pytest.mark.slow
def test_long_table_strided_subsample_and_lag_chunks(tmp_path):
    """> 2e6 steps: compute_profiles takes every 2nd step for the bin range, the flow
    check and the density, and every 3rd chunk for the lag noise estimate; the windows
    pick the same ones."""
    tr, truth = synthetic_tracks(n_frames=5400, rng=np.random.default_rng(5))
    tr = tr.sort_values(["frame", "particle"], ignore_index=True)
    p = tmp_path / "long.parquet"
    tr.to_parquet(p, index=False)
    sc = _scan(p, 1 << 20)
    assert sc["n_cand"] > 2_000_000
    kw = {"center": truth["center"], "inner_radius": truth["inner_radius"],
          "grain_diameter": truth["grain_diameter"], "rng": 3}
    _same(profiles_of_file(p, window_rows=300_000, **kw), compute_profiles(tr, **kw))


def test_input_checks(tables, tmp_path):
    out, truth = tables
    t, _ = out["grid"]
    kw = {"center": truth["center"], "inner_radius": truth["inner_radius"],
          "grain_diameter": truth["grain_diameter"]}
    by_particle = tmp_path / "bp.parquet"
    t.sort_values(["particle", "frame"]).to_parquet(by_particle, index=False)
    assert not is_frame_sorted(by_particle)
    with pytest.raises(InputDataError, match="not sorted by frame"):
        profiles_of_file(by_particle, **kw)
    dup = tmp_path / "dup.parquet"
    pd.concat([t.iloc[:5], t]).sort_values(["frame", "particle"]).to_parquet(dup, index=False)
    with pytest.raises(InputDataError, match="5 duplicate"):
        profiles_of_file(dup, **kw)
    nan = tmp_path / "nan.parquet"
    t.assign(x=t["x"].where(t.index != 7)).to_parquet(nan, index=False)
    with pytest.raises(InputDataError, match=r"'x' has 1 NaN/inf value\(s\) \(first at row 7\)"):
        profiles_of_file(nan, **kw)


def test_resume_after_sigkill_gives_the_uninterrupted_result(tables, tmp_path):
    """The CLI on a frame-sorted file checkpoints after each window: killed part-way, the
    same command refuses to start over, --resume finishes it with the uninterrupted
    table; progress lines on stderr; the checkpoint is gone afterwards."""
    out, truth = tables
    _, p = out["walk"]
    cx, cy = truth["center"]
    args = ["profiles", str(p), "--center", str(cx), str(cy), "--inner-radius",
            str(truth["inner_radius"]), "--grain-diameter", str(truth["grain_diameter"]),
            "--window-rows", "600"]
    ref = tmp_path / "ref.csv"
    assert main([*args, "-o", str(ref)]) == 0
    assert not checkpoint_path(ref).exists()
    res = tmp_path / "p.csv"
    ckpt = checkpoint_path(res)
    proc = subprocess.Popen([sys.executable, "-m", "granshear.cli", *args, "-o", str(res)],
                            stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    try:
        while True:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() - t0 < 120
            if (ckpt / "profiles-state.npz").exists():
                break
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL and not res.exists()
    with np.load(ckpt / "profiles-state.npz") as z:
        done = int(z["done_rows"])
    n_rows = len(pd.read_parquet(p, columns=["frame"]))
    assert 0 < done < n_rows
    assert main([*args, "-o", str(res)]) == 2  # refuses to start over the checkpoint
    assert main([*args, "-o", str(res), "--resume"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(res), pd.read_csv(ref), rtol=RTOL)
    assert not ckpt.exists()
    side = json.loads((tmp_path / "p.csv.meta.json").read_text())
    assert side["diagnostics"]["input"]["read"] == "in windows of frames"


def test_progress_lines(tables, tmp_path, capsys):
    out, truth = tables
    _, p = out["grid"]
    cx, cy = truth["center"]
    assert main(["profiles", str(p), "--center", str(cx), str(cy), "--inner-radius",
                 str(truth["inner_radius"]), "--grain-diameter", str(truth["grain_diameter"]),
                 "-o", str(tmp_path / "q.csv")]) == 0
    err = capsys.readouterr().err.splitlines()
    n = len(pd.read_parquet(p, columns=["frame"]))
    assert any(line.startswith(f"profiles: {n}/{n} rows (100%)") for line in err)


@pytest.mark.parametrize("fault", [OSError, KeyboardInterrupt])
def test_checkpoint_state_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch, fault):
    """A save that dies mid-write (a full disk: numpy's "81920 requested and 7936
    written"; or Ctrl-C) leaves the previous state, loadable, and no partial file: the
    state is written to a temporary file and renamed.  Written in place, the file was
    cut short and --resume failed on it."""
    import granshear.measure.profiles_stream as ps

    first = np.arange(12.0).reshape(4, 3)
    ps._save_state(tmp_path, F=first, n_lag=np.array(3), done_rows=np.array(600))

    def dies_mid_write(fh, **arrays):
        fh.write(b"PK\x03\x04" + b"\0" * 100)  # the start of a zip, then the failure
        raise fault("81920 requested and 7936 written") if fault is OSError else fault()
    monkeypatch.setattr(np, "savez", dies_mid_write)
    with pytest.raises(fault) as e:
        ps._save_state(tmp_path, F=first + 1, n_lag=np.array(4), done_rows=np.array(1200))
    monkeypatch.undo()
    if fault is OSError:  # named, for the CLI's one line
        assert "checkpoint could not be written" in str(e.value)
        assert e.value.filename == str(tmp_path / ps.STATE)
    assert [p.name for p in tmp_path.iterdir()] == [ps.STATE]
    with np.load(tmp_path / ps.STATE) as z:
        assert int(z["done_rows"]) == 600 and int(z["n_lag"]) == 3
        assert np.array_equal(z["F"], first)


def test_resume_continues_after_the_saved_windows(tables, tmp_path, monkeypatch,
                                                  interrupt_at_save):
    """Interrupted at the third save, the resumed run accumulates only the windows after
    the two saved ones (the equality of the result alone would also hold for a resume
    that ignored the state and started over), and gives the uninterrupted result."""
    import granshear.measure.profiles_stream as ps

    out, truth = tables
    _, p = out["compact"]
    kw = {"center": truth["center"], "inner_radius": truth["inner_radius"],
          "grain_diameter": truth["grain_diameter"], "rng": 3, "window_rows": 2000}
    real_acc, calls = ps._accumulate, {"n": 0}

    def counting(*a, **k):
        calls["n"] += 1
        return real_acc(*a, **k)
    monkeypatch.setattr(ps, "_accumulate", counting)
    ref = profiles_of_file(p, **kw)
    n_windows = calls["n"]
    assert n_windows > 4
    interrupt_at_save(3)
    with pytest.raises(KeyboardInterrupt):
        profiles_of_file(p, checkpoint=tmp_path / "ck", **kw)
    interrupt_at_save.disarm()
    calls["n"] = 0
    res = profiles_of_file(p, checkpoint=tmp_path / "ck", resume=True, **kw)
    assert calls["n"] == n_windows - 2
    _same(res, ref)


def test_library_refuses_a_csv_cut_short(tables, tmp_path):
    # the CLI checks this before calling profiles_of_file; the library must too
    out, truth = tables
    src = tmp_path / "cut.csv"
    src.write_bytes(out["grid"][1].with_suffix(".csv").read_bytes()[:-40])
    with pytest.raises(InputDataError, match="cut short"):
        profiles_of_file(src, center=truth["center"], inner_radius=truth["inner_radius"],
                         grain_diameter=truth["grain_diameter"])


def test_resume_refuses_an_input_changed_since(tables, tmp_path, interrupt_at_save):
    """The sums saved so far belong to the file as it was: touched (same bytes, new
    mtime) or rewritten, the input is not the one the checkpoint was made from."""
    import os

    from granshear.errors import InvalidParameterError

    out, truth = tables
    src = tmp_path / "t.parquet"
    src.write_bytes(out["grid"][1].read_bytes())
    kw = {"center": truth["center"], "inner_radius": truth["inner_radius"],
          "grain_diameter": truth["grain_diameter"], "rng": 3, "window_rows": 2000,
          "checkpoint": tmp_path / "ck"}

    interrupt_at_save(1)
    with pytest.raises(KeyboardInterrupt):
        profiles_of_file(src, **kw)
    interrupt_at_save.disarm()
    st = src.stat()
    os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    with pytest.raises(InvalidParameterError, match=r"input file \(changed since\)"):
        profiles_of_file(src, resume=True, **kw)


def test_streamed_ep_bound_is_compute_profiles(tables, tmp_path):
    """Steps with an end beyond max_ep are left out window by window exactly as in one
    pass, and their count survives a checkpoint."""
    out, truth = tables
    t, _ = out["compact"]
    t = t.copy()
    t.loc[t.index[::997], "ep"] = 300.0
    t.loc[t.index[5::1013], "ep"] = np.nan   # undetermined too: left out, the rest's ep used
    p = tmp_path / "bad.parquet"
    t.to_parquet(p, index=False)
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"],
              grain_diameter=truth["grain_diameter"], y_max=10, rng=3, noise_source="ep")
    ref = compute_profiles(t, **kw)
    assert ref.metadata["counts"]["steps_ep_above_max"] > 0
    assert ref.metadata["noise"]["method"] == "trackpy ep column"
    _same(profiles_of_file(p, window_rows=3000, **kw), ref)
    _same(profiles_of_file(p, window_rows=3000, checkpoint=tmp_path / "ck", **kw), ref)
    _same(profiles_of_file(p, window_rows=3000, checkpoint=tmp_path / "ck", resume=True, **kw),
          ref)
