"""The command-line shell: verbs, usage errors, exit codes."""

import subprocess
import sys

import pytest

from gazeshare.cli.main import VERBS, main


def test_no_verb_is_a_usage_error(capsys):
    assert main([]) == 2
    assert "usage" in capsys.readouterr().err


def test_unknown_verb_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2


@pytest.mark.parametrize("verb", ["calibrate", "run", "synth", "import"])
def test_a_typo_in_a_flag_points_at_the_verbs_own_help(verb, capsys):
    with pytest.raises(SystemExit) as exc:
        main([verb, "--no-such-flag"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"gazeshare {verb}: error: ")
    assert err[0].endswith(f"(see 'gazeshare {verb} --help')")
    if verb in ("calibrate", "run"):  # no required argument comes first
        assert "unrecognized arguments: --no-such-flag" in err[0]


def test_help_lists_every_verb(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for verb in VERBS:
        assert verb in out


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_every_verb_has_help(verb, capsys):
    try:
        code = main([verb, "--help"])
    except SystemExit as exc:
        code = exc.code
    if code == 2:  # a verb whose issue is not done yet says so in one line
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not implemented yet" in err[0]
    else:
        assert code == 0 and verb in capsys.readouterr().out


def test_console_script_is_installed():
    out = subprocess.run(
        [sys.executable, "-m", "gazeshare.cli.main", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.startswith("gazeshare ")
