"""The shared command-line contract: every ``mtt-*`` command reports a usage mistake (unknown
option, missing argument, bad value, unknown sub-command) as one ``PROG: error: ...`` line with
exit code 2, as it reports its own errors."""

from __future__ import annotations

from importlib.metadata import entry_points

import click
import pytest
from click.testing import CliRunner

from mtt_runtime.constants import parse_constant_options
from mtt_runtime.errors import InputError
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


# --constant NAME=VALUE (mtt-export: one value each) and NAME=V1,V2 (mtt-eval: a list each)
@pytest.mark.parametrize("items, lists, message", [
    (["window_influence"], False, "expected NAME=VALUE"),
    (["lr"], True, "expected NAME=VALUE[,VALUE...]"),
    (["search_size=300"], False, "not a tunable constant"),
    (["score_size=9"], True, "not a tunable constant"),
    (["penalty_k=abc"], False, "'abc' is not a number"),
    (["lr=abc"], True, "'abc' is not a number"),
    (["lr=0.1,0.2"], False, "'0.1,0.2' is not a number"),
    (["tau=nan"], False, "finite"),
    (["lr=0.1", "lr=0.2"], False, "lr: given twice"),
    (["lr=0.1", "lr=0.2"], True, "given twice (list its values: lr=V1,V2)"),
    (["lr="], True, "no value given"),
    (["lr=0.1,0.1"], True, "a value is given twice"),
    (["window_influence=1.5"], False, "window_influence must lie in [0, 1]"),
    (["lr=5"], False, "lr must lie in [0, 1], got 5"),
    (["lr=0.1,2"], True, "lr must lie in [0, 1], got 2"),
    (["penalty_k=-1"], False, "penalty_k must be non-negative"),
    (["motion_lead=1.5"], False, "motion_lead must lie in [0, 1]"),
    (["search_per_step=-2"], True, "search_per_step must be non-negative"),
    (["max_search_widening=0.5"], False, "max_search_widening must be at least 1"),
])
def test_constant_options_are_refused_in_one_line(items: list[str], lists: bool,
                                                  message: str) -> None:
    with pytest.raises(InputError) as caught:
        parse_constant_options(items, lists=lists)
    text = str(caught.value)
    assert text.startswith("--constant ") and message in text and "\n" not in text


def test_constant_options_keep_the_order_and_the_labels_given() -> None:
    assert parse_constant_options([" tau = 1.5 ", "lr=0.08"]) == {
        "tau": (("1.5",), (1.5,)), "lr": (("0.08",), (0.08,))}
    assert parse_constant_options(["lr=0.10, 0.2", "tau=-1e6"], lists=True) == {
        "lr": (("0.10", "0.2"), (0.1, 0.2)), "tau": (("-1e6",), (-1e6,))}
