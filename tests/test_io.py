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
