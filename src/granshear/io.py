"""Safe output: atomic writes, no silent overwrite, JSON sidecars.

Every file granshear writes goes through :func:`atomic_output`: the content is
written to a temporary file in the destination folder and renamed into place
only when complete, so nothing half-written is ever left behind.  An existing
destination is refused unless ``force=True``.  :func:`write_sidecar` records the
parameters, library versions and diagnostics of a result beside it, as
``<output>.meta.json`` (every output, whatever its suffix: ``profiles.csv.meta.json``,
``fit.json.meta.json``).  Readers go through :func:`find_sidecar` / :func:`read_sidecar`,
which also accept the names of granshear 0.x (``profiles.csv.json``, ``fit.meta.json``)
with a one-line deprecation notice.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import os
import platform
import shlex
import sys
import tempfile
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputDataError, InvalidParameterError, OutputExistsError

__all__ = [
    "atomic_output", "check_checkpoint", "check_csv_complete", "check_output",
    "create_checkpoint", "file_fingerprint", "named_os_error", "find_sidecar", "read_json",
    "read_sidecar", "read_toml",
    "sidecar_path", "to_jsonable", "versions", "write_json", "write_sidecar", "SIDECAR_SUFFIX",
]

logger = logging.getLogger(__name__)

#: what every sidecar's name adds to its output's full name
SIDECAR_SUFFIX = ".meta.json"


def _identity(p: Path):
    try:
        st = p.stat()
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns, st.st_size)


@contextlib.contextmanager
def written_together(*paths: str | os.PathLike):
    """Files written as one result (an output and its sidecar): if the block does not
    complete (an error, Ctrl-C, SIGTERM), the ones it wrote are removed, so that no output
    is left without its sidecar.  A file the block did not touch is left alone."""
    ps = [Path(p) for p in paths]
    before = [_identity(p) for p in ps]
    try:
        yield
    except BaseException:
        for p, ident in zip(ps, before):
            now = _identity(p)
            if now is not None and now != ident:
                with contextlib.suppress(OSError):
                    p.unlink()
        raise


def check_output(path: str | os.PathLike, *, force: bool = False, name: str = "output",
                 suffixes: tuple[str, ...] | None = None, inputs=()) -> Path:
    """Return ``path`` as a Path after checking it may be written.

    ``suffixes``, when given, are the file name endings the writer produces
    (``(".png",)`` for a figure); any other is refused.  ``inputs`` are the command's
    input files (None entries ignored): an output that is one of them (the same file,
    by any path or link) is refused even with ``force``.

    Raises
    ------
    OutputExistsError
        If the file exists and ``force`` is false.
    InvalidParameterError
        If its folder does not exist.
    """
    p = Path(path)
    if p.is_dir():
        msg = f"{name} {str(p)!r} is a folder; give a file name"
        raise InvalidParameterError(msg)
    if p.is_symlink() and not p.exists():
        # exists() is False for a link loop or a dangling link: the atomic rename replaced
        # the link itself, without --force (fit -o loop.json wrote with exit 0)
        msg = (f"{name} {str(p)!r} is a symbolic link that loops or whose target is missing; "
               "remove the link or choose another name")
        raise InvalidParameterError(msg)
    for src in inputs:  # --force would overwrite the input it is reading
        if src is not None and p.exists() and Path(src).exists():
            try:
                same = os.path.samefile(p, src)
            except OSError:
                same = False
            if same:
                msg = (f"{name} {str(p)!r} is the input {str(src)!r}; write the output to "
                       "another file (inputs are never overwritten, even with --force)")
                raise InvalidParameterError(msg)
    if suffixes and p.suffix.lower() not in suffixes:
        msg = (f"{name} {str(p)!r} must end in {' or '.join(suffixes)} (the format written), "
               f"got {p.suffix or 'no suffix'!r}")
        raise InvalidParameterError(msg)
    if p.exists() and not force:
        msg = f"{name} {str(p)!r} already exists; choose another name or pass --force to overwrite"
        raise OutputExistsError(msg)
    if not p.parent.exists():
        msg = f"{name} {str(p)!r}: folder {str(p.parent)!r} does not exist; create it first"
        raise InvalidParameterError(msg)
    _probe_writable(p, name)
    return p


def _temp_beside(p: Path, name: str, suffix: str) -> Path:
    """A new empty hidden file in ``p``'s folder; an OSError naming ``name`` if it cannot be."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=suffix, dir=p.parent)
    except OSError as exc:
        raise OSError(exc.errno, f"{name} cannot be written there ({exc.strerror})",
                      str(p)) from None
    os.close(fd)
    return Path(tmp)


def _probe_writable(p: Path, name: str) -> None:
    """Fail now, not after the work, if ``p``'s folder cannot take a new file."""
    os.unlink(_temp_beside(p, name, ".probe"))


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, force: bool = False, mode: str = "w",
                  name: str = "output") -> Iterator[Any]:
    """Open a temporary file that replaces ``path`` only if the block succeeds.

    Yields an open file object (``mode`` ``"w"`` or ``"wb"``), or, with
    ``mode=None``, the temporary path itself for writers that want a filename.
    """
    p = check_output(path, force=force, name=name)
    tmp_path = _temp_beside(p, name, ".part")
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; honour the user's umask
    try:
        if mode is None:
            yield tmp_path
        else:
            with open(tmp_path, mode) as fh:
                yield fh
        if p.exists() and not force:  # appeared meanwhile
            msg = f"{name} {str(p)!r} appeared while writing; not overwritten (use --force)"
            raise OutputExistsError(msg)
        os.replace(tmp_path, p)
    except OutputExistsError:  # a FileExistsError: not to be renamed "could not be written"
        raise
    except OSError as exc:
        raise named_os_error(exc, p, name) from exc
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def named_os_error(exc: OSError, path, name: str) -> OSError:
    """``exc`` itself if it names a file, else an OSError naming ``path`` (as ``name``).

    A writer's error often lacks the path (a full disk: pyarrow's "Error writing bytes
    to file ... No space left on device", numpy's "81920 requested and 7936 written"
    without even an errno); the user must learn which file could not be written.
    """
    if exc.filename is not None and exc.errno is not None:
        return exc
    p = Path(path)
    code = exc.errno
    if code is None and _nearly_full(p.parent):
        code = errno.ENOSPC
    if code is None and "No space left on device" in str(exc):
        code = errno.ENOSPC
    cause = exc.strerror or str(exc) or type(exc).__name__
    return OSError(code, f"{name} could not be written ({cause})", str(p))


def create_checkpoint(folder, manifest: Mapping[str, Any], *, name: str = "manifest.json") -> Path:
    """Create the checkpoint folder ``folder`` holding ``manifest`` as JSON ``name``.

    All or nothing: when the manifest cannot be written (a full disk), the folder is
    removed again and the OSError names the checkpoint, so no empty checkpoint is left
    to be mistaken for a resumable run.
    """
    import shutil

    folder = Path(folder)
    folder.mkdir(parents=False)
    tmp = folder / f".{name}.part"
    try:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
        os.replace(tmp, folder / name)
    except OSError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        raise named_os_error(exc, folder / name, "checkpoint") from exc
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return folder


def check_csv_complete(path, *, name: str = "input") -> None:
    """Refuse a CSV file whose last line has fewer fields than its header.

    A copy or a write cut short ends mid-line; pandas fills the missing fields of that
    row with NaN (an ``ep`` column with one NaN silently switched ``profiles`` to another
    noise estimate).  Reads the first and last 64 KiB only.

    Raises
    ------
    InputDataError
        If the last line is incomplete.
    """
    import csv

    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(1 << 16)
            size = fh.seek(0, os.SEEK_END)
            fh.seek(max(0, size - (1 << 16)))
            tail = fh.read()
    except OSError:
        return  # the reader says why
    lines = head.splitlines()
    if not lines:
        return
    end = tail.rstrip(b"\r\n").splitlines()
    if not end:
        return

    def fields(raw: bytes) -> int:
        row = next(csv.reader([raw.decode("utf-8", "replace")]), [])
        return len(row)

    n_head, n_last = fields(lines[0]), fields(end[-1])
    if n_last < n_head:
        cut = "" if tail.endswith((b"\n", b"\r")) else ", no newline at the end"
        msg = (f"{name} {str(p)!r}: the last line has {n_last} of the header's {n_head} "
               f"fields{cut}: the file was cut short (an interrupted copy or write?); copy "
               "or write it again, or delete that line")
        raise InputDataError(msg)


def check_checkpoint(folder, manifest: Mapping[str, Any], *, resume: bool,
                     name: str = "manifest.json") -> bool:
    """Whether the checkpoint ``folder`` exists and may be resumed with ``manifest``.

    Raises
    ------
    InvalidParameterError
        If it exists without ``resume``, or was made with other parameters or input
        (the message names them: ``parameters.bin_width``, ``input``).
    InputDataError
        If its manifest cannot be read.
    """
    folder = Path(folder)
    if not folder.exists():
        return False
    if not resume:
        msg = (f"checkpoint folder {str(folder)!r} exists (an interrupted run?); pass "
               "--resume to continue it, or delete the folder to start again")
        raise InvalidParameterError(msg)
    try:
        old = json.loads((folder / name).read_text())
    except (OSError, ValueError) as exc:
        msg = (f"checkpoint folder {str(folder)!r} has no readable {name} ({exc}); "
               "delete the folder to start again")
        raise InputDataError(msg) from exc
    if old != manifest:
        diff = []
        for k in sorted(set(old) | set(manifest)):
            a, b = old.get(k), manifest.get(k)
            if a == b:
                continue
            if isinstance(a, dict) and isinstance(b, dict) and k != "input":
                diff += [f"{k}.{j}" for j in sorted(set(a) | set(b)) if a.get(j) != b.get(j)]
            else:
                diff.append("input file (changed since)" if k == "input" else k)
        msg = (f"cannot resume from {str(folder)!r}: it was made with other "
               f"{', '.join(diff)}; rerun the interrupted command unchanged, or delete the "
               "folder to start again")
        raise InvalidParameterError(msg)
    return True


def _nearly_full(folder: Path) -> bool:
    """Whether ``folder``'s file system has less than 1 MiB free."""
    import shutil

    try:
        return shutil.disk_usage(folder).free < (1 << 20)
    except OSError:
        return False


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _read_document(path, what: str, kind: str, parse, errors, fix: str | None):
    """Parse the text file ``path`` with ``parse``; every failure is one InputDataError line
    that names ``what`` (the flag or the file's role) and the path."""
    p = Path(path)
    if p.is_dir():
        msg = f"{what}: {str(p)!r} is a folder; give a {kind} file"
        raise InputDataError(msg)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        msg = (f"{what}: cannot read file {str(p)!r}: not found (it does not exist; check "
               "the path)")
        raise InputDataError(msg) from None
    except OSError as exc:
        msg = f"{what}: cannot read file {str(p)!r}: {exc.strerror or exc}"
        raise InputDataError(msg) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        msg = f"{what}: {str(p)!r} is not a text (UTF-8) file; give a {kind} file"
        raise InputDataError(msg) from None
    try:
        return parse(text)
    except errors as exc:
        msg = f"{what}: {str(p)!r} is not valid {kind}: {exc}" + (f"; {fix}" if fix else "")
        raise InputDataError(msg) from None


def read_toml(path: str | os.PathLike, *, what: str) -> dict[str, Any]:
    """The parsed TOML file ``path``; ``what`` names it in the message (``"--closure"``).

    Raises
    ------
    InputDataError
        If the path does not exist, is a folder, cannot be read, is not UTF-8 text or
        not valid TOML.
    """
    import tomllib

    return _read_document(path, what, "TOML", tomllib.loads, tomllib.TOMLDecodeError, None)


def read_json(path: str | os.PathLike, *, what: str, fix: str | None = None) -> Any:
    """The parsed JSON file ``path``; ``what`` names it in the message (``"--fit"``), and
    ``fix``, if given, ends the message of a file that is not JSON (how to write a good one).

    Raises
    ------
    InputDataError
        If the path does not exist, is a folder, cannot be read, is not UTF-8 text or
        not valid JSON.
    """
    return _read_document(path, what, "JSON", json.loads, ValueError, fix)


def file_fingerprint(path: str | os.PathLike) -> dict[str, Any]:
    """Identity of an input file: its path, size (bytes), mtime (ISO) and SHA-256 of the
    content."""
    import hashlib

    p = Path(path)
    h = hashlib.sha256()
    with open(p, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    st = p.stat()
    return {"path": str(p), "size": st.st_size,
            "mtime": datetime.fromtimestamp(st.st_mtime, timezone.utc).isoformat(
                timespec="seconds"),
            "sha256": h.hexdigest()}


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of an output file: ``<path>.meta.json`` (the one naming rule)."""
    p = Path(path)
    return p.with_name(p.name + SIDECAR_SUFFIX)


def _legacy_sidecar_path(path: str | os.PathLike) -> Path:
    """The name granshear 0.x gave the sidecar: ``<path>.json``, ``<stem>.meta.json`` for .json."""
    p = Path(path)
    if p.suffix == ".json":
        return p.with_name(p.stem + ".meta.json")
    return p.with_name(p.name + ".json")


_NOTIFIED: set[str] = set()


def find_sidecar(path: str | os.PathLike) -> Path | None:
    """The sidecar of ``path`` that exists: the current name, else the old one (with a
    one-line deprecation notice on the ``granshear.io`` logger), else ``None``."""
    new = sidecar_path(path)
    if new.is_file():
        return new
    old = _legacy_sidecar_path(path)
    if old != new and old.is_file():
        if str(old) not in _NOTIFIED:
            _NOTIFIED.add(str(old))
            logger.warning("sidecar %r has the old name; granshear now writes %r (rename it: "
                           "mv %s %s)", str(old), str(new), _quote(old), _quote(new))
        return old
    return None


def _quote(p: Path) -> str:
    return shlex.quote(str(p))


def read_sidecar(path: str | os.PathLike, *, required: bool = False,
                 what: str = "sidecar") -> dict[str, Any] | None:
    """The parsed sidecar of ``path`` (see :func:`find_sidecar`), or ``None`` if it has none.

    Raises
    ------
    InputDataError
        If ``required`` and there is none, or if it is not a JSON object.
    """
    side = find_sidecar(path)
    if side is None:
        if required:
            msg = (f"{what} of {str(path)!r} not found (expected {str(sidecar_path(path))!r}); "
                   "write it with the granshear command that made the file")
            raise InputDataError(msg)
        return None
    try:
        data = json.loads(side.read_text())
    except (UnicodeDecodeError, ValueError) as exc:
        msg = f"{what} {str(side)!r} is not valid JSON ({exc}); rewrite it or remove it"
        raise InputDataError(msg) from None
    if not isinstance(data, dict):
        msg = f"{what} {str(side)!r} is not a JSON object; rewrite it or remove it"
        raise InputDataError(msg)
    return data


def versions() -> dict[str, str]:
    """Versions of Python, granshear and the numerical libraries in use."""
    out = {"python": platform.python_version(), "platform": sys.platform}
    for pkg in ("granshear", "numpy", "scipy", "pandas", "matplotlib", "trackpy", "pims",
                "tifffile", "dask"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, Paths and non-finite floats into JSON values."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | os.PathLike, data: Mapping[str, Any], *, force: bool = False,
               name: str = "output") -> Path:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_output(path, force=force, name=name) as fh:
        json.dump(to_jsonable(data), fh, indent=2, sort_keys=False)
        fh.write("\n")
    return Path(path)


def write_sidecar(output: str | os.PathLike, *, command: str, parameters: Mapping[str, Any],
                  diagnostics: Mapping[str, Any] | None = None,
                  warnings: list[str] | None = None, force: bool = False,
                  command_line: str | None = None) -> Path:
    """Write the JSON sidecar of ``output`` with parameters, versions and diagnostics.

    ``command`` is the stage (``"profiles"``); ``command_line`` the full command
    as typed, when known.
    """
    data = {
        "output": str(output),
        "command": command,
        "command_line": command_line,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "parameters": dict(parameters),
        "diagnostics": dict(diagnostics or {}),
        "warnings": list(warnings or []),
        "versions": versions(),
    }
    return write_json(sidecar_path(output), data, force=force, name="sidecar")
