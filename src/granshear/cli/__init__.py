"""Command-line interface: ``granshear <stage> ...``.

The one layer that parses arguments, prints, and turns failures into one line
on stderr and an exit code; no library module imports it.  Each command group
lives in its own module of this package exposing ``register(subparsers)``;
``main(argv)`` gathers them and can be called from tests.

Exit codes: 0 success; 1 a computation failed (e.g. no convergence) or an
unexpected internal error; 2 bad input (argument, path, file content); 130
interrupted by Ctrl-C; 143 terminated by SIGTERM.  An interrupted command
leaves nothing at its output paths (every writer renames a temporary file into
place only when complete, and removes the temporary on any exit).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import shlex
import signal
import sys
import threading
import time
import warnings

from ..errors import ConvergenceError, GranshearError

__all__ = ["main", "build_parser"]

# command-group modules of this package, in the order of ``granshear --help``
_STAGES = ("model", "track", "calibrate", "profiles", "fit", "fit_model", "compare", "force",
           "dynamics",
           "demo", "dem")

#: every command: its module and its one-line help, so that the parser lists the
#: commands without importing their modules (and scipy, pandas, ... with them);
#: ``tests/cli/test_lazy_parser.py`` checks this table against the modules' parsers
_COMMANDS = {
    "model": ("model", "the continuum model: flow curve, profiles, finite cell"),
    "track": ("track", "locate and link the grains of a movie -> track table"),
    "track-batch": ("track", "track many movies at once (dask)"),
    "calibrate": ("calibrate", "calibrations a user films: the fixed light's offset of "
                  "the located grains"),
    "profiles": ("profiles", "velocity and fluctuation profiles from tracks"),
    "fit": ("fit", "fit the two-region model and the fluctuation/shear-rate scaling"),
    "report": ("fit", "HTML report with the figures of the fit and the model flow curve"),
    "fit-model": ("fit_model", "fit the closure coefficients of the exact model to "
                  "profiles (and a measured friction); report what is constrained"),
    "compare": ("compare", "fit the paper's model, mu(I), nonlocal fluidity and kinetic "
                "theory to the same profiles and rank them"),
    "force": ("force", "shear stress and stick-slip analysis of the force-sensor record"),
    "dynamics": ("dynamics", "spring-slider: stick-slip vs steady sliding"),
    "demo": ("demo", "the whole pipeline on a synthetic experiment with the paper's numbers: "
             "movie -> tracks -> profiles -> fit -> report"),
    "dem": ("dem", "particle simulations of the sheared cell (LAMMPS)"),
}
_ALL = "*"


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block) that points to ``--help``."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Terminated(BaseException):
    """Raised from the SIGTERM handler so that cleanup (``finally``) runs."""


def build_parser(command: str | None = _ALL) -> argparse.ArgumentParser:
    """The ``granshear`` argument parser.

    Parameters
    ----------
    command : str or None
        ``"*"`` (default): every command group registered, the complete parser
        (the documentation's CLI reference, tests).  A command name: only the
        module of that command registered, the other commands listed by name
        and one-line help alone (what :func:`main` builds, so that start-up
        imports one command's dependencies, not all of them).  None or an
        unknown name: every command listed only (``granshear --help``).
    """
    from .. import __version__

    parser = _Parser(
        prog="granshear",
        description="Dense granular shear flow: model, measurement, fit and report "
        "(Bocquet, Losert, Schalk, Lubensky & Gollub, PRE 65, 011307).")
    parser.add_argument("--version", action="version", version=f"granshear {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log progress details; show the traceback of an internal error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = _COMMANDS.get(command, (None,))[0]
    for name in _STAGES:
        if command == _ALL or name == wanted:
            importlib.import_module(f"{__name__}.{name}").register(sub)
        else:
            for cmd, (module, help_line) in _COMMANDS.items():
                if module == name:
                    sub.add_parser(cmd, help=help_line, add_help=False)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The command word of a command line: the first argument that is not one of the
    top-level flags (none of which takes a value)."""
    for a in argv:
        if a == "--":
            return None
        if not a.startswith("-"):
            return a
    return None


class _CommandFormatter(logging.Formatter):
    """granshear's own warnings as the commands print theirs, ``granshear profiles:
    warning: ...``: a new user met three forms in one pipeline (``WARNING
    granshear.measure.profiles: ...``, ``warning: ...``, ``granshear track: warning:
    ...``) and took the first for an internal log.  Other libraries' records keep their
    level and logger name (``WARNING matplotlib: ...``), which say where they come from;
    ``-v`` shows every record in that form."""

    def __init__(self, prog: str):
        super().__init__("%(levelname)s %(name)s: %(message)s")
        self.prog = prog

    def format(self, record: logging.LogRecord) -> str:
        if record.name.split(".")[0] == "granshear" and record.levelno >= logging.WARNING:
            return f"{self.prog}: {record.levelname.lower()}: {record.getMessage()}"
        return super().format(record)


def _not_handled_elsewhere(record: logging.LogRecord) -> bool:
    """Drop records a library's own handler already printed (trackpy installs one at
    import), so that every library warning reaches the terminal once."""
    lg = logging.getLogger(record.name)
    while lg is not None and lg is not logging.getLogger():
        if lg.handlers:
            return False
        if not lg.propagate:
            break
        lg = lg.parent
    return True


def _permission_hint(path) -> str:
    """What would fix a refused access to ``path``: read a file, or write a folder."""
    p = None if path is None else os.fsdecode(path)
    if p is not None and os.path.isfile(p) and not os.access(p, os.R_OK):
        return "; choose a file you can read"
    if p is not None and os.path.isfile(p):
        return "; choose a file (and a folder) you can write"
    return "; choose a folder you can write"


def _describe_os_error(exc: OSError) -> str:
    """``path: cause`` for an OSError (both paths for a rename)."""
    cause = exc.strerror or str(exc) or type(exc).__name__
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    where = " -> ".join(repr(os.fsdecode(p)) for p in paths)
    hint = ""
    if isinstance(exc, PermissionError):
        hint = _permission_hint(paths[0] if paths else None)
    elif exc.errno is not None and exc.errno == 28:  # ENOSPC
        hint = "; free some space or write elsewhere"
    return f"{where}: {cause}{hint}" if where else f"{cause}{hint}"


#: signal bookkeeping of the outermost ``main`` call (nested calls share it)
_SIGNALS = {"depth": 0, "seen": None, "handled": False, "thread": None}


def acknowledge_signal() -> None:
    """The interruption has been caught and cleanup is under way: stop re-delivering it."""
    _SIGNALS["handled"] = True


def _redeliver(signum: int) -> None:
    # an exception raised by a signal handler is swallowed when it lands inside a C
    # callback (numba's JIT, ctypes): send the signal again until main has caught it
    for _ in range(20):
        time.sleep(0.5)
        if _SIGNALS["handled"]:
            return
        os.kill(os.getpid(), signum)


@contextlib.contextmanager
def _signals_raise(final: bool = False):
    """SIGINT -> KeyboardInterrupt, SIGTERM -> _Terminated in the main thread, so that
    cleanup (``finally``) runs, re-delivered if the first exception was swallowed.

    With ``final`` (the process's own command, ``main()`` of the ``granshear`` entry
    point) a caught signal ends the process: from the outermost exit on, both signals
    are ignored instead of handed back to Python's default handler, so that no late
    one (a re-delivery, a second Ctrl-C) can raise outside every handler while the
    process reports 130/143 and exits (it died with -2 in the demo's SIGINT test under
    load, after both stages had said "interrupted").  In-process callers keep theirs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    outermost = _SIGNALS["depth"] == 0
    if outermost:
        _SIGNALS.update(seen=None, handled=False, thread=None)

    def handler(signum, frame):
        if _SIGNALS["handled"]:
            return  # already unwinding: let the cleanup finish
        if _SIGNALS["seen"] is None:
            _SIGNALS["seen"] = signum
            t = threading.Thread(target=_redeliver, args=(signum,), daemon=True)
            _SIGNALS["thread"] = t
            t.start()
        raise _Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    try:
        old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    except (ValueError, OSError):  # not allowed here (embedded interpreter)
        yield
        return
    previous_hook = sys.unraisablehook

    def quiet_hook(unraisable):  # our signal exception swallowed in a C callback: re-sent
        if not isinstance(unraisable.exc_value, (KeyboardInterrupt, _Terminated)):
            previous_hook(unraisable)

    sys.unraisablehook = quiet_hook
    _SIGNALS["depth"] += 1
    try:
        yield
    finally:
        _SIGNALS["depth"] -= 1
        sys.unraisablehook = previous_hook
        thread = _SIGNALS.pop("thread", None) if outermost else None
        if thread is not None:
            # unwinding from the signal (or done): stop re-delivering it, and wait for the
            # re-delivery thread, so that none of its signals lands after this process has
            # begun to exit (where the default handler would kill it: exit -2, not 130)
            _SIGNALS["handled"] = True
            thread.join(timeout=10.0)
        ending = outermost and final and _SIGNALS["seen"] is not None
        for sig, h in old.items():
            signal.signal(sig, signal.SIG_IGN if ending else h)


def _signal_in_chain(exc: BaseException):
    """(word, exit code) if a Ctrl-C or SIGTERM is among the causes of ``exc``."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, KeyboardInterrupt):
            return "interrupted", 130
        if isinstance(exc, _Terminated):
            return "terminated", 143
        exc = exc.__cause__ or exc.__context__
    return None


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit code (see the module docstring)."""
    parser = build_parser(_command_of(sys.argv[1:] if argv is None else list(argv)))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a one-line usage error
        return exc.code if isinstance(exc.code, int) else 2
    # the full command line, for the sidecars (``granshear profiles t.csv --center ...``)
    args.command_line = shlex.join(["granshear", *(sys.argv[1:] if argv is None else argv)])
    prog = f"granshear {getattr(args, 'command', None) or ''}".rstrip()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", force=True)
    for h in logging.getLogger().handlers:
        h.addFilter(_not_handled_elsewhere)
        if not args.verbose:
            h.setFormatter(_CommandFormatter(prog))
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    with _numeric_warnings(prog, args.verbose) as done:
        rc = _run(args, prog, final=argv is None)
        done(rc)
    return rc


@contextlib.contextmanager
def _numeric_warnings(prog: str, verbose: bool):
    """Collect numpy's floating-point RuntimeWarnings (overflow, invalid value, ...) instead
    of printing each with its source line: a failed command says why in its one error
    line, a successful one adds a single note line; ``-v`` shows them all as they come."""
    seen: list[str] = []
    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if verbose or not issubclass(category, RuntimeWarning):
            previous(message, category, filename, lineno, file, line)
            return
        seen.append(f"{message} ({os.path.basename(filename)}:{lineno})")

    def done(rc: int) -> None:
        if rc == 0 and seen:
            print(f"{prog}: note: {len(seen)} floating-point warning(s) on the way (first: "
                  f"{seen[0]}); rerun with -v to see them",
                  file=sys.stderr)

    warnings.showwarning = show
    try:
        yield done
    finally:
        warnings.showwarning = previous


def _left(args) -> str:
    """What an interrupted command left: nothing, or (``args.kept``, set by the command)
    the checkpoint it keeps for ``--resume``."""
    kept = getattr(args, "kept", None)
    if kept:
        return f"the outputs were not written; {kept}"
    return "nothing was left at the output paths"


def _run(args, prog: str, final: bool = False) -> int:
    """``args.func(args)`` with every failure turned into one line and an exit code."""
    try:
        with _signals_raise(final):
            return int(args.func(args) or 0)
    except ConvergenceError as exc:
        print(f"{prog}: failed: {exc}", file=sys.stderr)
        return 1
    except GranshearError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        acknowledge_signal()
        print(f"{prog}: interrupted; {_left(args)}", file=sys.stderr)
        return 130
    except _Terminated:
        acknowledge_signal()
        print(f"{prog}: terminated; {_left(args)}", file=sys.stderr)
        return 143
    except BrokenPipeError:
        with contextlib.suppress(OSError):
            sys.stderr.close()
        return 1
    except OSError as exc:
        kept = getattr(args, "kept", None)
        print(f"{prog}: error: {_describe_os_error(exc)}" + (f"; {kept}" if kept else ""),
              file=sys.stderr)
        return 2
    except MemoryError:
        # a command that checkpoints (profiles' windows, track's chunks) keeps them: say
        # where, or the next run is refused for a folder the user was never told about
        kept = getattr(args, "kept", None)
        print(f"{prog}: error: out of memory; use a smaller input or chunked processing"
              + (f"; {kept}" if kept else ""), file=sys.stderr)
        return 1
    except Exception as exc:  # a bug: one line, the traceback with -v
        signal_cause = _signal_in_chain(exc)
        if signal_cause is not None:  # e.g. Ctrl-C while an extension module initialised
            acknowledge_signal()
            print(f"{prog}: {signal_cause[0]}; {_left(args)}", file=sys.stderr)
            return signal_cause[1]
        if args.verbose:
            raise
        print(f"{prog}: internal error: {type(exc).__name__}: {exc} (a granshear bug; "
              f"rerun with -v for the traceback and please report it)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
