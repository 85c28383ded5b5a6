"""What every ``mtt-*`` command shares: the one-line error contract and option parsing."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import click

from mtt_runtime.errors import InputError, MttError

F = TypeVar("F", bound=Callable[..., Any])


def fail(prog: str, message: str, code: int = 2) -> None:
    click.echo(f"{prog}: error: {message}", err=True)
    sys.exit(code)


def user_errors(prog: str) -> Callable[[F], F]:
    """Turn an ``MttError`` into ``PROG: error: MESSAGE`` on stderr and exit code 2."""

    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def inner(*args: Any, **kwargs: Any) -> Any:
            try:
                return fn(*args, **kwargs)
            except MttError as exc:
                fail(prog, str(exc))
            except KeyboardInterrupt:
                click.echo(f"{prog}: interrupted", err=True)
                sys.exit(130)

        return inner  # type: ignore[return-value]

    return wrap


def parse_box_option(text: str) -> tuple[float, float, float, float]:
    """``x,y,w,h`` -> floats, or InputError (one line)."""
    from mtt_runtime.frontends.video import parse_box

    try:
        return parse_box(text)
    except InputError as exc:
        raise InputError(f"--init: {exc}") from None
