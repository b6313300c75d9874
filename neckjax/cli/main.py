"""Command-line front end: ``neckjax <command> ...``. No physics here.

Each command lives in ``neckjax/cli/commands/<name>.py`` and defines ``add_arguments(parser)`` and
``run(args) -> int``. Modules are imported only when their command is used, so ``neckjax --help``
stays fast.

Errors in the user's input (files, options, configurations) end the command with one line on
stderr, ``neckjax COMMAND: error: ...`` naming the file, field or option and what was expected, and
exit status 2; nothing is written. A failed solve exits with 3, Ctrl-C with 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("neckjax.cli.commands.simulate", "simulate one head-neck response to a T1 pulse"),
    "fit": ("neckjax.cli.commands.fit", "fit stiffness, damping and lengths to experimental corridors"),
    "frustum": ("neckjax.cli.commands.frustum", "crush a foam-filled frustum absorber (thesis ch. 7)"),
    "data": ("neckjax.cli.commands.data", "list, fetch and describe the public experimental datasets"),
    "rate": ("neckjax.cli.commands.rate", "rate a model against an experiment's corridors (ISO/TS 18571)"),
    "population": ("neckjax.cli.commands.population", "run or resume an occupant population study (TOML)"),
    "sensitivity": ("neckjax.cli.commands.sensitivity", "criterion gradients, elasticities and Sobol' indices"),
    "design": ("neckjax.cli.commands.design", "design a frustum absorber seat for the neck (NIC, Nij, Nkm)"),
}


#: commands that run with the step loop as one kernel unless NECKJAX_LOOP_KERNELS=0
#: (neckjax.core.loop_kernels; docs/performance.md, "The step loop as one kernel"). Measured on the
#: whole command: a population ran faster; one `simulate` took longer (its longer first compile
#: and larger executable outweigh a solve of tens of ms); fits compiled slower and ran no faster.
LOOP_KERNEL_COMMANDS = ("population",)


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def out_dir(text: str):
    """argparse type of ``--out``: a non-empty folder path (``--out ""`` would be the working
    directory, and the stale-output cleanup would act there)."""
    from pathlib import Path

    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder path, got an empty string (for the "
                                         "working directory say '.')")
    return Path(text)


def _finite(text: str, *, strict: bool) -> float:
    bound = "> 0" if strict else ">= 0"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number {bound}, got {text!r}") from None
    if not ((v > 0 if strict else v >= 0) and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number {bound}, got {text}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return _finite(text, strict=True)


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return _finite(text, strict=False)


def _os_message(err: OSError) -> str:
    """``PATH: reason`` for an OSError (no errno, no Python repr)."""
    what = err.strerror or str(err)
    if err.filename is not None:
        return f"{err.filename}: {what.lower() if what else what}"
    return what


def _parser(selected: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="neckjax",
        description="Differentiable simulator of the head and cervical spine in car crashes.",
    )
    parser.add_argument("--version", action="store_true", help="print the package version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == selected:
            importlib.import_module(module).add_arguments(p)
    return parser


def _quit_now(signum, frame) -> None:
    """SIGINT while the program exits after a Ctrl-C: end at once. A ``KeyboardInterrupt`` raised
    inside the interpreter's exit handlers (worker pools' and threads' joins, JAX's) would print
    "Exception ignored in atexit callback ... KeyboardInterrupt" instead."""
    import os

    os._exit(130)


def _on_sigint(signum, frame) -> None:
    """SIGINT handler of the program: ``KeyboardInterrupt``, except inside a garbage-collector
    callback (JAX registers one), where Python would print "Exception ignored in ..." and drop the
    interrupt, so that the run went on: there the interrupt is raised again 50 ms later."""
    import gc
    import signal

    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    f = frame
    while f is not None:
        if f.f_code in codes:
            signal.setitimer(signal.ITIMER_REAL, 0.05)  # SIGALRM: this handler again
            return
        f = f.f_back
    raise KeyboardInterrupt


def _install_sigint() -> None:
    import signal
    import threading

    if threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            signal.signal(signal.SIGINT, _on_sigint)
            signal.signal(signal.SIGALRM, _on_sigint)


def _exit_at_once(status: int) -> None:
    """End the program now: the exit handlers run (``atexit``), the standard streams are flushed,
    and the interpreter's own teardown is skipped (``os._exit``): tearing down JAX's modules and
    its CPU client took about a tenth of the time of a second ``neckjax simulate`` process
    (CHANGELOG.md, 2026-12-25). Every file the commands write is closed (and renamed into place)
    before they return. Not done while another non-daemon thread runs (it is joined as usual)."""
    import atexit
    import os
    import threading

    main_thread = threading.main_thread()
    if any(t is not main_thread and not t.daemon for t in threading.enumerate()):
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (``neckjax ... | head``): nothing to save
            pass
    os._exit(status)


def main(argv: list[str] | None = None) -> int:
    """Run ``neckjax ARGV``; returns the exit status. Called with no ``argv`` (as the program),
    Ctrl-C is never lost in a garbage-collector callback (:func:`_on_sigint`) and ends the command
    with its one line on stderr and status 130; a second Ctrl-C while exiting quits at once; the
    program then ends without the interpreter's teardown (:func:`_exit_at_once`)."""
    program = argv is None
    status = _main(argv, program)
    if program and isinstance(status, int):
        _exit_at_once(status)
    return status


def _main(argv: list[str] | None, program: bool) -> int:
    if program:
        _install_sigint()
    argv = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in argv if not a.startswith("-")), None)
    if selected not in COMMANDS:
        selected = None
    args = _parser(selected).parse_args(argv)
    if args.version:
        from neckjax.core.version import __version__

        print(__version__)
        return 0
    if args.command is None:
        _parser(None).print_help()
        return 2
    if program:  # the solver's step loop as one kernel, in this process and its workers
        from neckjax.core import loop_kernels

        loop_kernels.from_environment(default=args.command in LOOP_KERNEL_COMMANDS)
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args) or 0)
    except ValueError as err:  # user errors: one clear line, no traceback
        print(f"neckjax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # missing, unreadable or unwritable paths
        msg = str(err) if isinstance(err, FileNotFoundError) and err.filename is None else _os_message(err)
        print(f"neckjax {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if program:  # exit handlers run next (pools, semaphores): no KeyboardInterrupt in them
            import signal

            signal.signal(signal.SIGINT, _quit_now)
            if hasattr(signal, "setitimer"):
                signal.setitimer(signal.ITIMER_REAL, 0)  # no re-raise pending
        print(f"neckjax {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
