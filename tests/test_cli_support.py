"""The shared command-line contract: every ``mtt-*`` command reports a usage mistake (unknown
option, missing argument, bad value, unknown sub-command) as one ``PROG: error: ...`` line with
exit code 2, as it reports its own errors."""

from __future__ import annotations

from importlib.metadata import entry_points

import click
import pytest
from click.testing import CliRunner

from mtt_runtime.frontends.cli_support import NUMBER

# Every console script the package installs (pyproject.toml's [project.scripts]).
_SCRIPTS = {e.name: e for e in entry_points(group="console_scripts") if e.name.startswith("mtt-")}


def _command(entry) -> click.Command:
    if entry.module.startswith("mtt_export"):
        pytest.importorskip("torch")
    return entry.load()


def _one_error_line(prog: str, result) -> str:
    assert result.exit_code == 2, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    return lines[0]


@pytest.mark.parametrize("prog", sorted(_SCRIPTS))
def test_unknown_option_is_one_line(prog: str) -> None:
    assert len(_SCRIPTS) == 9
    result = CliRunner().invoke(_command(_SCRIPTS[prog]), ["--no-such-option"])
    assert "--no-such-option" in _one_error_line(prog, result)


def test_missing_argument_and_bad_value_are_one_line() -> None:
    run = _command(_SCRIPTS["mtt-run"])
    line = _one_error_line("mtt-run", CliRunner().invoke(run, []))
    assert "Missing argument 'VIDEO'" in line and "mtt-run -h" in line
    line = _one_error_line("mtt-run", CliRunner().invoke(run, ["v.mp4", "--init", "1,2,3,4",
                                                               "--frames", "x"]))
    assert "--frames" in line


def test_sub_command_errors_name_the_program() -> None:
    group = _command(_SCRIPTS["mtt-checkpoint"])
    line = _one_error_line("mtt-checkpoint", CliRunner().invoke(group, ["nope"]))
    assert "No such command 'nope'" in line
    line = _one_error_line("mtt-checkpoint",
                           CliRunner().invoke(group, ["random", "x.pt", "--seed", "abc"]))
    assert "--seed" in line and "mtt-checkpoint random -h" in line


def test_help_still_exits_zero() -> None:
    result = CliRunner().invoke(_command(_SCRIPTS["mtt-run"]), ["-h"])
    assert result.exit_code == 0 and "Usage: mtt-run" in result.output


@pytest.mark.parametrize("text", ["1_0", "nan", "inf", "abc", ""])
def test_number_option_refuses(text: str) -> None:
    @click.command()
    @click.option("--x", type=NUMBER)
    def command(x: float) -> None:
        click.echo(x)

    result = CliRunner().invoke(command, ["--x", text])
    assert result.exit_code == 2 and "--x" in result.output


def test_number_option_reads_plain_numbers() -> None:
    @click.command()
    @click.option("--x", type=NUMBER)
    def command(x: float) -> None:
        click.echo(repr(x))

    assert CliRunner().invoke(command, ["--x", "-2.5e1"]).output == "-25.0\n"
