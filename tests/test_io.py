"""granshear.io's all-or-nothing writers, on their own (the CLI tests reach them only
through a full disk): atomic_output and create_checkpoint."""

import os
import stat

import pytest

from granshear.errors import OutputExistsError
from granshear.io import atomic_output, create_checkpoint


def test_failed_block_leaves_the_old_file_and_no_partial(tmp_path):
    out = tmp_path / "t.csv"
    out.write_text("old\n")
    with pytest.raises(ZeroDivisionError), atomic_output(out, force=True) as fh:
        fh.write("half of the new")
        1 / 0  # noqa: B018
    assert out.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_output_that_appears_while_writing_is_not_overwritten(tmp_path):
    """Another process writes the output while ours is busy (the check at the start
    saw no file): without --force it is kept and ours is refused, leaving no partial.
    (The OutputExistsError, a FileExistsError, was caught as an OSError and came out as
    "output could not be written (output ... appeared while writing ...)", errno None.)"""
    out = tmp_path / "t.csv"
    with pytest.raises(OutputExistsError) as e, atomic_output(out) as fh:
        fh.write("ours\n")
        out.write_text("theirs\n")
    assert str(e.value).startswith(f"output {str(out)!r} appeared while writing")
    assert out.read_text() == "theirs\n"
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]
    with atomic_output(out, force=True) as fh:  # with force it is replaced
        fh.write("ours\n")
    assert out.read_text() == "ours\n"


def test_output_permissions_follow_the_umask(tmp_path):
    # mkstemp makes 0600; the output must be what open() would have made
    old = os.umask(0o027)
    try:
        with atomic_output(tmp_path / "t.csv") as fh:
            fh.write("x\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "t.csv").stat().st_mode) == 0o640


@pytest.mark.parametrize("fault", [OSError, KeyboardInterrupt])
def test_checkpoint_interrupted_while_writing_its_manifest_leaves_no_folder(
        tmp_path, monkeypatch, fault):
    """A folder without its manifest would be refused by --resume ("no readable
    manifest.json") and block the rerun: Ctrl-C or a full disk leave nothing."""
    def dies(self, *a, **k):
        raise fault("No space left on device") if fault is OSError else fault()
    monkeypatch.setattr("pathlib.Path.write_text", dies)
    with pytest.raises(fault):
        create_checkpoint(tmp_path / "x.checkpoint", {"a": 1})
    assert list(tmp_path.iterdir()) == []


def test_check_checkpoint_names_what_differs_and_refuses_without_resume(tmp_path):
    from granshear.errors import InputDataError, InvalidParameterError
    from granshear.io import check_checkpoint

    man = {"format": 1, "input": {"path": "/a", "bytes": 10, "mtime_ns": 5},
           "parameters": {"bin_width": 1.0, "n_boot": 200}}
    assert check_checkpoint(tmp_path / "none", man, resume=True) is False
    folder = create_checkpoint(tmp_path / "ck", man)
    assert check_checkpoint(folder, man, resume=True) is True
    with pytest.raises(InvalidParameterError, match="exists .*--resume"):
        check_checkpoint(folder, man, resume=False)
    other = {**man, "input": {**man["input"], "mtime_ns": 6},
             "parameters": {"bin_width": 2.0, "n_boot": 200}}
    with pytest.raises(InvalidParameterError) as e:
        check_checkpoint(folder, other, resume=True)
    assert "input file (changed since), parameters.bin_width;" in str(e.value)
    assert "n_boot" not in str(e.value)
    (folder / "manifest.json").write_text("{cut sh")
    with pytest.raises(InputDataError, match="no readable manifest.json"):
        check_checkpoint(folder, man, resume=True)


@pytest.mark.parametrize("content, words", [
    (None, ["--fit: cannot read file", "not found (it does not exist"]),
    ("dir", ["--fit:", "is a folder; give a JSON file"]),
    (b"\xff\xfe\x00", ["--fit:", "is not a text (UTF-8) file; give a JSON file"]),
    ("{not json", ["--fit:", "is not valid JSON: Expecting", "; write it again"]),
])
def test_read_json_failures_are_one_line_naming_the_file(tmp_path, content, words):
    """One reader for the JSON inputs (--fit, --compare, a light-offset calibration): each
    failure is one InputDataError line naming the flag and the path."""
    from granshear.errors import InputDataError
    from granshear.io import read_json

    p = tmp_path / "f.json"
    if content == "dir":
        p.mkdir()
    elif isinstance(content, bytes):
        p.write_bytes(content)
    elif content is not None:
        p.write_text(content)
    with pytest.raises(InputDataError) as err:
        read_json(p, what="--fit", fix="write it again")
    msg = str(err.value)
    assert "\n" not in msg and repr(str(p)) in msg
    assert all(w in msg for w in words), msg
    p2 = tmp_path / "g.json"
    p2.write_text('{"a": [1, 2.5]}')
    assert read_json(p2, what="--fit") == {"a": [1, 2.5]}


def test_the_calibration_and_the_fit_read_json_alike(tmp_path, capsys):
    """A light-offset calibration and `granshear report --fit` share the reader: the same
    wording for a folder and for bad JSON (the calibration once said 'Is a directory')."""
    from granshear.cli import main
    from granshear.errors import InputDataError
    from granshear.measure.calibrate import read_light_offset

    (tmp_path / "d.json").mkdir()
    (tmp_path / "b.json").write_text("[1,")
    for name, tail in (("d.json", "is a folder; give a JSON file"),
                       ("b.json", "is not valid JSON")):
        with pytest.raises(InputDataError, match=tail):
            read_light_offset(tmp_path / name)
        rc = main(["report", "--profiles", str(tmp_path / "p.csv"), "--fit",
                   str(tmp_path / name), "-o", str(tmp_path / "r")])
        err = capsys.readouterr().err
        assert rc == 2 and tail in err, err
    with pytest.raises(InputDataError, match="; write it with 'granshear calibrate"):
        read_light_offset(tmp_path / "b.json")


def test_the_temporary_output_is_hidden_beside_the_output(tmp_path):
    """io._temp_beside: the partial file is a hidden one in the output's own folder (so
    the final rename stays on one file system and a listing of the folder skips it)."""
    out = tmp_path / "sub" / "profiles.csv"
    out.parent.mkdir()
    with atomic_output(out, mode=None) as tmp:
        assert tmp.parent == out.parent and tmp.name.startswith(".profiles.csv.")
        assert tmp.name.endswith(".part") and tmp.exists()
        tmp.write_text("x\n")
    assert out.read_text() == "x\n" and sorted(os.listdir(out.parent)) == ["profiles.csv"]
