"""What every ``mtt-*`` command shares: the one-line error contract and option parsing."""

from __future__ import annotations

import contextlib
import functools
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import click

from mtt_runtime.errors import InputError, MttError, plain_float

F = TypeVar("F", bound=Callable[..., Any])
HELP_OPTIONS = ["-h", "--help"]


def fail(prog: str, message: str, code: int = 2) -> None:
    click.echo(f"{prog}: error: {message}", err=True)
    sys.exit(code)


class Terminated(BaseException):
    """SIGTERM, raised in the main thread as Ctrl-C raises KeyboardInterrupt: what a command
    staged is discarded on the way out (no ``except Exception`` stops it), and it exits 143."""


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Inside the block, SIGTERM raises :class:`Terminated` in the main thread (once: a second
    one while the first unwinds is ignored, so the clean-up runs to its end). A process forked
    inside keeps the default action. The handler before is restored afterwards."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    owner = os.getpid()
    fired: list[int] = []

    def handler(signum: int, frame: object) -> None:
        if os.getpid() != owner:  # a forked child: die as it would have
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        if not fired:
            fired.append(signum)
            raise Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def user_errors(prog: str) -> Callable[[F], F]:
    """Turn an ``MttError`` into ``PROG: error: MESSAGE`` on stderr and exit code 2; Ctrl-C
    (SIGINT) and SIGTERM into one line and exit codes 130 and 143."""

    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def inner(*args: Any, **kwargs: Any) -> Any:
            try:
                with sigterm_raises():
                    return fn(*args, **kwargs)
            except MttError as exc:
                fail(prog, str(exc))
            except KeyboardInterrupt:
                click.echo(f"{prog}: interrupted", err=True)
                sys.exit(130)
            except Terminated:
                click.echo(f"{prog}: terminated", err=True)
                sys.exit(143)

        return inner  # type: ignore[return-value]

    return wrap


class OneLineError(click.ClickException):
    """A click usage error shown as ``PROG: error: MESSAGE (try 'PROG -h')`` on one line; click's
    own display takes four (usage, hint, blank, message)."""

    def __init__(self, prog: str, command_path: str, source: click.ClickException) -> None:
        super().__init__(source.format_message())
        self.exit_code = source.exit_code
        self.prog = prog
        self.command_path = command_path

    def show(self, file: Any = None) -> None:
        hint = f" (try '{self.command_path} -h')" if self.command_path else ""
        message = self.format_message().rstrip(".")
        click.echo(f"{self.prog}: error: {message}{hint}", err=True, file=file)


def _one_line(ctx_or_parent: click.Context | None, command: click.Command,
              exc: click.ClickException) -> click.ClickException:
    if isinstance(exc, OneLineError | click.exceptions.NoArgsIsHelpError):
        return exc  # the latter is the help text itself, shown when no argument is given
    root = ctx_or_parent.find_root().command if ctx_or_parent is not None else command
    failed = getattr(exc, "ctx", None)
    path = failed.command_path if isinstance(failed, click.Context) else ""
    return OneLineError(root.name or "mtt", path, exc)


class _OneLineErrors:
    """Parsing and dispatch errors (unknown option, missing argument, bad value, unknown
    sub-command) become :class:`OneLineError`; ``-h`` works beside ``--help``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        settings = dict(kwargs.pop("context_settings", None) or {})
        settings.setdefault("help_option_names", HELP_OPTIONS)
        super().__init__(*args, context_settings=settings, **kwargs)  # type: ignore[call-arg]

    def make_context(self, info_name: str | None, args: list[str],
                     parent: click.Context | None = None, **extra: Any) -> click.Context:
        try:
            return super().make_context(info_name, args, parent, **extra)  # type: ignore[misc]
        except click.ClickException as exc:
            raise _one_line(parent, self, exc) from None  # type: ignore[arg-type]

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)  # type: ignore[misc]
        except click.ClickException as exc:
            raise _one_line(ctx, self, exc) from None  # type: ignore[arg-type]


class MttCommand(_OneLineErrors, click.Command):
    """The click command class of every ``mtt-*`` command."""


class MttGroup(_OneLineErrors, click.Group):
    """The click group class of ``mtt-*`` commands with sub-commands."""

    command_class = MttCommand


class StrictFloat(click.ParamType):
    """A finite float written as a plain number: Python's ``float`` also takes ``1_0`` (10),
    ``nan`` and ``inf``, none of which a user means as an option value."""

    name = "number"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> float:
        try:
            number = value if isinstance(value, float) else plain_float(str(value).strip())
        except ValueError:
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


NUMBER = StrictFloat()


def parse_box_option(text: str) -> tuple[float, float, float, float]:
    """``x,y,w,h`` -> floats, or InputError (one line)."""
    from mtt_runtime.frontends.video import parse_box

    try:
        return parse_box(text)
    except InputError as exc:
        raise InputError(f"--init: {exc}") from None
